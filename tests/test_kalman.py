"""The Kalman state-estimation sensor and the fast scalar path of the dynamics it relies on."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import pickle

import numpy as np
import pytest
import scipy.linalg
from linkages import OTHER_MECHANISM as OTHER

from vsensor_env.evaluation.metrics import force_metrics
from vsensor_env.physics.dynamics import ground_reactions, inverse_dynamics, joint_path, kinematics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.kalman import (
    DEFAULT_MODES,
    KalmanEstimator,
    force_std,
    reaction_jacobian,
)

MECH = FourBarMechanism()
FS = 60.0
SIGMA_MM = 1.5  # centroid noise per marker coordinate


def _clean(mech, theta):
    p1x, p1y, p2x, p2y, *_ = joint_path(mech, np.asarray(theta, dtype=float))
    return 1000.0 * np.stack([p1x, p1y, p2x, p2y], axis=1)


def _noise(rng, n, sigma_mm):
    """Each marker's own centroid noise, seen relative to the noisy P0."""
    n0, n1, n2 = rng.normal(0.0, sigma_mm, size=(3, n, 2))
    return np.concatenate([n1 - n0, n2 - n0], axis=1)


def _points(mech, theta, rng, sigma_mm=SIGMA_MM):
    """Noisy [x1, y1, x2, y2] mm of P1, P2 relative to P0, each marker with its own noise."""
    return _clean(mech, theta) + _noise(rng, len(theta), sigma_mm)


def _smooth_motion(n, fs=FS):
    """A crank speeding up and down (rad, rad/s, rad/s^2), 6-20 rad/s."""
    t = np.arange(n) / fs
    om = 2 * np.pi * 0.4
    speed = 13.0 + 7.0 * np.sin(om * t)
    angle = 0.3 + 13.0 * t + 7.0 / om * (1.0 - np.cos(om * t))
    return angle, speed, 7.0 * om * np.cos(om * t)


def _one_mode(q):
    return [{"kind": "accelerating", "q": q, "sojourn_s": 1.0}]


# --------------------------------------------------------------------- fast scalar dynamics
@pytest.mark.parametrize("mech", [MECH, OTHER], ids=["default", "other"])
def test_scalar_dynamics_path_equals_array_path(mech):
    rng = np.random.default_rng(0)
    th, w, al = rng.uniform(-7, 7, 50), rng.uniform(-25, 25, 50), rng.uniform(-40, 40, 50)
    kin, dyn = kinematics(mech, th, w, al), inverse_dynamics(mech, th, w, al)
    path = joint_path(mech, th)
    for k in range(0, 50, 7):
        one = (float(th[k]), float(w[k]), float(al[k]))
        kin1, dyn1 = kinematics(mech, *one), inverse_dynamics(mech, *one)
        for f in dataclasses.fields(kin1):
            np.testing.assert_allclose(getattr(kin1, f.name), getattr(kin, f.name)[k], atol=1e-12)
        for f in dataclasses.fields(dyn1):
            np.testing.assert_allclose(getattr(dyn1, f.name), getattr(dyn, f.name)[k], atol=1e-12)
        np.testing.assert_allclose(joint_path(mech, one[0]), [c[k] for c in path], atol=1e-12)
        np.testing.assert_allclose(ground_reactions(mech, *one), dyn.reactions[k], atol=1e-12)
    np.testing.assert_array_equal(np.stack(ground_reactions(mech, th, w, al), -1), dyn.reactions)
    # The per-frame paths stay in floats.
    assert isinstance(joint_path(mech, 0.5)[0], float)
    assert isinstance(ground_reactions(mech, 0.5, 1.0, 2.0)[0], float)


def test_joint_path_derivatives_match_the_kinematic_velocities():
    th = np.linspace(-3, 3, 41)
    _, _, _, _, d1x, d1y, d2x, d2y = joint_path(OTHER, th)
    h = 1e-6
    plus, minus = kinematics(OTHER, th + h), kinematics(OTHER, th - h)
    np.testing.assert_allclose(np.stack([d1x, d1y], 1), (plus.p1 - minus.p1) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(np.stack([d2x, d2y], 1), (plus.p2 - minus.p2) / (2 * h), atol=1e-8)


# --------------------------------------------------------------------- known answers
def test_constant_speed_reaches_the_steady_state_of_the_linear_model():
    """P1 only: the reduced angle measurement has a constant variance s / J, J = a^2 / 2 mm^2,
    so a one-mode filter is a linear time-invariant Kalman filter whose covariance converges to
    the solution of the discrete algebraic Riccati equation."""
    n, q, speed = 1500, 50.0, 11.0
    theta = 0.2 + speed * np.arange(n) / FS
    pts = _points(MECH, theta, np.random.default_rng(1))
    pts[:, 2:] = np.nan
    est = KalmanEstimator(MECH, frame_rate=FS, modes=_one_mode(q))
    run = est.crank_state_run(pts)
    noise = run["noise_std_mm"][-1]
    assert noise == pytest.approx(SIGMA_MM, rel=0.05)  # set from the residuals, not given
    dt, a_mm = 1.0 / FS, 1000.0 * MECH.crank_length
    F = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    G = np.array([[dt * dt / 2], [dt], [1.0]])
    H = np.array([[1.0, 0.0, 0.0]])
    r = noise**2 / (a_mm**2 / 2.0)
    prior = scipy.linalg.solve_discrete_are(F.T, H.T, q * dt * (G @ G.T), np.array([[r]]))
    post = prior - prior @ H.T @ H @ prior / (prior[0, 0] + r)
    np.testing.assert_allclose(run["cov"][-1], post, rtol=1e-3)
    err = run["state"][500:] - np.stack([theta, np.full(n, speed), np.zeros(n)], 1)[500:]
    ratio = np.sqrt(np.mean(err**2, axis=0) / np.diag(post))
    # The angle error is as predicted; speed and acceleration err less than the random-walk
    # model allows, because this crank's acceleration does not wander.
    assert 0.85 < ratio[0] < 1.15 and np.all(ratio[1:] < 1.15), ratio


def test_filter_locks_onto_a_noisy_crank_and_beats_finite_differences():
    n = 900
    th, w, al = _smooth_motion(n)
    pts = _points(MECH, th, np.random.default_rng(2))
    state = KalmanEstimator(MECH, frame_rate=FS).crank_state_run(pts)["state"]
    raw = np.unwrap(np.arctan2(pts[:, 1], pts[:, 0]))  # P1 alone, frame by frame
    rms = np.sqrt(np.mean((state[60:] - np.stack([th, w, al], 1)[60:]) ** 2, axis=0))
    assert rms[0] < 0.6 * np.sqrt(np.mean((raw[60:] - th[60:]) ** 2))
    assert rms[1] < 0.4 * np.sqrt(np.mean((np.gradient(raw)[60:] * FS - w[60:]) ** 2))
    assert rms[2] < 0.4 * np.std(al)


# --------------------------------------------------------------------- streaming and batch
def test_batch_equals_streaming_with_lost_markers():
    n = 400
    th, _, _ = _smooth_motion(n)
    pts = _points(MECH, th, np.random.default_rng(3))
    pts[:3, :2] = np.nan  # no angle to start from yet
    pts[100:110, 2:] = np.nan
    pts[150:154] = np.nan
    est = KalmanEstimator(MECH, frame_rate=FS)
    forces, std = est.predict_run(pts, return_std=True)
    est.reset()
    out = [est.update(row, return_std=True) for row in pts]
    np.testing.assert_allclose(np.array([o[0] for o in out]), forces, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(np.array([o[1] for o in out]), std, rtol=1e-9, atol=1e-9)
    est.reset()
    np.testing.assert_allclose(np.array([est.update(row) for row in pts]), forces, rtol=1e-12)
    assert np.isnan(forces[:3]).all() and np.isfinite(forces[3:]).all()
    assert est.window == 1 and est.causal


def test_a_copied_or_pickled_filter_goes_on_exactly_as_the_original():
    """The per-frame float functions are closures: a copy rebuilds them from the mechanism."""
    th, _, _ = _smooth_motion(200)
    pts = _points(MECH, th, np.random.default_rng(5))
    est = KalmanEstimator(MECH, frame_rate=FS, calibrate=True, window=3, harmonics=1)
    for row in pts[:100]:
        est.update(row)
    clones = [pickle.loads(pickle.dumps(est)), copy.deepcopy(est)]
    for row in pts[100:]:
        want = est.update(row, return_std=True)
        for clone in clones:
            got = clone.update(row, return_std=True)
            assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def test_lost_markers_widen_the_interval_and_recover():
    n = 600
    th, w, al = _smooth_motion(n)
    truth = inverse_dynamics(MECH, th, w, al).reactions
    full = _points(MECH, th, np.random.default_rng(4))
    pts = full.copy()
    pts[300:312] = np.nan  # both joints lost for 12 frames
    pts[400:430, :2] = np.nan  # P1 lost for 30 frames
    est = KalmanEstimator(MECH, frame_rate=FS)
    forces, std = est.predict_run(pts, return_std=True)
    ref_forces, ref_std = est.predict_run(full, return_std=True)
    ratio = std / ref_std  # the same frames without the gaps
    assert np.all(ratio[299] < 1.01)
    # Wider at the end of the gap: by 1.2-5x here (the force least moved by the angle least;
    # over 20 noise seeds its median is 1.9x).
    assert np.all(ratio[311] > 1.2)
    assert np.all(ratio[330:340] < 1.2)  # and narrow again within a few frames after it
    assert np.all(ratio[400:430].mean(axis=0) > 1.05)  # one joint alone measures less
    assert np.isfinite(forces).all()  # estimates through the gaps, from the prediction
    late = slice(330, 390)
    err = np.sqrt(np.mean((forces[late] - truth[late]) ** 2, axis=0))
    ref = np.sqrt(np.mean((ref_forces[late] - truth[late]) ** 2, axis=0))
    assert np.all(err < 1.3 * ref), (err, ref)


# --------------------------------------------------------------------- smoother and std
def test_smoother_beats_the_filter_and_is_offline():
    n = 600
    th, w, al = _smooth_motion(n)
    truth = inverse_dynamics(MECH, th, w, al).reactions
    pts = _points(MECH, th, np.random.default_rng(5))
    filt = KalmanEstimator(MECH, frame_rate=FS).predict_run(pts)
    smoother = KalmanEstimator(MECH, frame_rate=FS, smoother=True)
    smooth = smoother.predict_run(pts)
    mf = force_metrics(truth[30:], filt[30:])
    ms = force_metrics(truth[30:], smooth[30:])
    for f in ("F_xA", "F_yA", "F_xB", "F_yB"):
        assert ms[f]["nrmse_pct"] < 0.7 * mf[f]["nrmse_pct"]
    assert not smoother.causal
    with pytest.raises(RuntimeError, match="offline"):
        smoother.update(pts[0])


@pytest.mark.parametrize("smoother", [False, True], ids=["filter", "smoother"])
def test_std_covers_the_error(smoother):
    n = 900
    th, w, al = _smooth_motion(n)
    truth = inverse_dynamics(MECH, th, w, al).reactions
    pts = _points(MECH, th, np.random.default_rng(6))
    forces, std = KalmanEstimator(MECH, frame_rate=FS, smoother=smoother).predict_run(
        pts, return_std=True
    )
    z = np.abs(forces[30:] - truth[30:]) / std[30:]
    one, two = (z <= 1).mean(axis=0), (z <= 2).mean(axis=0)
    if smoother:
        # Conservative on this smooth motion: the random-walk model does not know that the
        # acceleration is a sinusoid.
        assert np.all((one > 0.6) & (two > 0.9)), (one, two)
    else:
        assert np.all((one > 0.55) & (one < 0.85)), one
        assert np.all((two > 0.85) & (two < 0.995)), two


def _mixture_mass(est, run, forces, std, k):
    """Per frame and force, the share of the filter's mode mixture within +- k std of its
    force estimate (each mode's Gaussian through the reactions' Jacobian at the combined
    state, as the filter's std is linearised)."""
    from scipy.stats import norm

    ok = run["output_ok"]
    state = run["state"][ok]
    _, *jac = reaction_jacobian(MECH, state[:, 0], state[:, 1], state[:, 2])
    d = np.stack([np.stack(c, axis=-1) for c in jac], axis=-1)  # (n, 4 forces, 3)
    mass = np.zeros((len(state), forces.shape[1]))
    for j in range(len(est.modes)):
        cov = run["mode_covs"][ok, j].copy()
        cov[:, 0, 0] += run["cal_theta_var"][ok]
        m = np.einsum("nfk,nk->nf", d, run["mode_states"][ok, j] - state)
        sd = np.sqrt(np.einsum("nfk,nkl,nfl->nf", d, cov, d))
        w = run["mode_probabilities"][ok, j, None]
        lim = k * std[ok]
        mass += w * (norm.cdf((lim - m) / sd) - norm.cdf((-lim - m) / sd))
    return mass


def test_std_is_the_mode_mixtures_central_interval():
    """The std is the sigma whose +- 1.5 sigma holds 86.6 % of the mode mixture, as for one
    Gaussian; in a constant-speed hold that is the constant-speed mode's own interval, not
    widened by the improbable accelerating modes' width (the mean-absolute-deviation rule
    before it was 1.1-1.2x wider there, its 1 sigma covering 82-89 % of a constant-speed
    run's frames)."""
    n = 600
    th = 0.4 + 2.0 * np.pi * 1.5 * np.arange(n) / FS  # 1.5 rev/s
    pts = _points(MECH, th, np.random.default_rng(11))
    est = KalmanEstimator(MECH, frame_rate=FS)
    run = est.crank_state_run(pts)
    forces, std = est.forces_of_run(run, return_std=True)
    mass = _mixture_mass(est, run, forces, std, 1.5)[120:]  # the hold, settled
    assert np.abs(mass - math.erf(1.5 / math.sqrt(2.0))).max() < 1e-3, mass.min()
    # The constant-speed mode's own std (about the combined estimate): what the hold's
    # interval is, where that mode has most of the probability.
    ok = run["output_ok"]
    x = run["mode_states"][ok, 0]
    own = force_std(MECH, x, run["mode_covs"][ok, 0])[120:]
    ratio = std[ok][120:] / own
    assert np.median(run["mode_probabilities"][ok, 0][120:]) > 0.95
    assert 0.97 < np.median(ratio) < 1.04, np.median(ratio, axis=0)
    old = KalmanEstimator(MECH, frame_rate=FS, mixture_std="mean_abs")
    assert np.median(old.forces_of_run(run, return_std=True)[1][ok][120:] / own) > 1.08
    with pytest.raises(ValueError, match="mixture_std"):
        KalmanEstimator(MECH, mixture_std="variance")


@pytest.mark.parametrize("n_modes", [2, 3])
def test_central_std_streams_as_in_batch(n_modes):
    """The float path (written out for three modes, a loop otherwise) and the array path."""
    th, _, _ = _smooth_motion(300)
    pts = _points(MECH, th, np.random.default_rng(12))
    est = KalmanEstimator(MECH, frame_rate=FS, modes=DEFAULT_MODES[:n_modes])
    _, std = est.predict_run(pts, return_std=True)
    est.reset()
    streamed = np.array([est.update(row, return_std=True)[1] for row in pts])
    np.testing.assert_allclose(streamed, std, rtol=1e-9)


def test_force_std_matches_a_numerical_jacobian():
    rng = np.random.default_rng(7)
    state = np.array([0.7, 12.0, -5.0])
    a = rng.normal(size=(3, 3)) * [0.01, 0.2, 3.0]
    cov = a @ a.T
    jac = np.empty((4, 3))
    for i, h in enumerate((1e-6, 1e-5, 1e-4)):
        step = np.zeros(3)
        step[i] = h
        hi = inverse_dynamics(MECH, *(state + step)).reactions
        lo = inverse_dynamics(MECH, *(state - step)).reactions
        jac[:, i] = (hi - lo) / (2 * h)
    expected = np.sqrt(np.einsum("ia,ab,ib->i", jac, cov, jac))
    np.testing.assert_allclose(force_std(MECH, state, cov), expected, rtol=1e-4)
    batch = force_std(MECH, np.tile(state, (3, 1)), np.tile(cov, (3, 1, 1)))
    np.testing.assert_allclose(batch, np.tile(expected, (3, 1)), rtol=1e-4)


# --------------------------------------------------------------------- configuration
def test_config_round_trip_and_errors():
    est = KalmanEstimator(MECH, frame_rate=30.0, smoother=True)
    config = json.loads(json.dumps(est.to_dict()))
    back = KalmanEstimator.from_dict(config, mechanism=MECH, frame_rate=30.0)
    assert back.to_dict() == est.to_dict() and back.smoother and back.frame_rate == 30.0
    assert [m["q"] for m in back.modes] == [m["q"] for m in DEFAULT_MODES]
    with pytest.raises(ValueError, match="kind"):
        KalmanEstimator(MECH, modes=[{"kind": "jerk", "q": 1.0, "sojourn_s": 1.0}])
    with pytest.raises(ValueError, match="sojourn_s"):
        KalmanEstimator(MECH, modes=[{"kind": "accelerating", "q": 1.0, "sojourn_s": 0}])
    with pytest.raises(ValueError, match="frame_rate"):
        KalmanEstimator(MECH, frame_rate=-1.0)
    with pytest.raises(ValueError, match="estimator"):
        KalmanEstimator.from_dict({"estimator": "multibody"}, mechanism=MECH, frame_rate=FS)
    with pytest.raises(ValueError, match="4 values"):
        KalmanEstimator(MECH).update([1.0, 2.0])
    assert math.isclose(sum(KalmanEstimator(MECH).mode_probabilities), 1.0)


# --------------------------------------------------------------------- motion blur
def _blurred_points(mech, angle_at, t, exposure_s, rng, sigma_mm, m=24):
    """Centroids averaged over the exposure [t - e, t] (what a blurred marker's centroid is:
    the mean of the joints over m instants), plus noise."""
    taus = exposure_s * (np.arange(m) + 0.5) / m
    clean = np.mean([_clean(mech, angle_at(t - tau)) for tau in taus], axis=0)
    return clean + _noise(rng, len(t), sigma_mm)


def test_exposure_model_removes_the_blur_lag():
    """A 1/120 s exposure lags the centroids by half of it (0.08 rad at 19 rad/s) and pulls
    them towards the centres of their paths; knowing the exposure, the filter and smoother
    measure the mean angle over it and are as good as without blur."""
    n, e = 600, 1.0 / 120.0
    om = 2 * np.pi * 0.4

    def angle_at(t):
        return 0.3 + 13.0 * t + 7.0 / om * (1.0 - np.cos(om * t))

    t = np.arange(n) / FS
    th, w, al = _smooth_motion(n)
    truth = inverse_dynamics(MECH, th, w, al).reactions
    rng = np.random.default_rng(8)
    blurred = _blurred_points(MECH, angle_at, t, e, rng, sigma_mm=0.05)
    sharp = _points(MECH, th, np.random.default_rng(9), sigma_mm=0.05)

    def worst(pts, **kw):
        est = KalmanEstimator(MECH, frame_rate=FS, **kw)
        m = force_metrics(truth[30:], est.predict_run(pts)[30:])
        return max(m[f]["nrmse_pct"] for f in ("F_xA", "F_yA", "F_xB", "F_yB"))

    for smoother in (False, True):
        plain = worst(blurred, smoother=smoother)
        modelled = worst(blurred, smoother=smoother, exposure_s=e)
        reference = worst(sharp, smoother=smoother)
        assert plain > 1.0  # the lag alone
        assert modelled < 0.1 * plain and modelled < 2.0 * reference + 0.02, (
            plain,
            modelled,
            reference,
        )
    with pytest.raises(ValueError, match="exposure_s"):
        KalmanEstimator(MECH, frame_rate=FS, exposure_s=1.0 / 30.0)
    est = KalmanEstimator(MECH, frame_rate=FS, exposure_s=e)
    back = KalmanEstimator.from_dict(json.loads(json.dumps(est.to_dict())), mechanism=MECH,
                                     frame_rate=FS)  # fmt: skip
    assert back.exposure_s == e


# --------------------------------------------------------------------- dropouts (issue 18)
def test_a_lost_pivot_is_held_and_the_interval_stays_narrow():
    """The benchmark's dropout scenario (bursts of one lost marker). A lost P0 no longer hides
    both joints: the measurement chain holds it at the mean of its measured positions (a fixed
    pivot), so through every burst of 5 frames or more the std stays within 1.2x of the std
    without the dropouts, and the error over the run within 1.1x. (Both joints really lost widen the
    interval: test_lost_markers_widen_the_interval_and_recover.)"""
    from vsensor_env.apps.benchmark import suite_scenarios
    from vsensor_env.measurement.chain import px_to_points_mm
    from vsensor_env.sensors.registry import make_sensor

    data = suite_scenarios("default", names=["dropout"])[0].generate()
    full = px_to_points_mm(
        data["true_px"] + data["centroid_offsets_px"], float(data["episode_mm_per_px"][0])
    )  # what the camera saw before the markers were hidden
    sensor = make_sensor("kalman")
    pred, std = sensor.predict(data["points"], return_std=True)
    ref_pred, ref = sensor.predict(full, return_std=True)
    ratio = std / ref
    blind = ~data["visible"][:, 0]
    assert np.isfinite(data["points"][blind]).all()  # P1, P2 still measured
    edges = np.flatnonzero(np.diff(np.r_[0, blind.astype(int), 0])).reshape(-1, 2)
    bursts = [(a, b) for a, b in edges if b - a >= 5 and b + 10 < len(blind)]
    assert len(bursts) >= 5
    end = np.array([ratio[b - 1].max() for _, b in bursts])
    assert np.all(end < 1.2), end
    truth = data["reactions"]
    err = force_metrics(truth[2:], pred[2:])
    err_ref = force_metrics(truth[2:], ref_pred[2:])
    for f in ("F_xA", "F_yA", "F_xB", "F_yB"):
        assert err[f]["nrmse_pct"] < 1.1 * err_ref[f]["nrmse_pct"], f


@pytest.mark.parametrize("mech", [MECH, OTHER], ids=["default", "other"])
def test_reaction_table_matches_the_exact_jacobian(mech):
    from vsensor_env.sensors.kalman import ReactionTable, reaction_jacobian

    rng = np.random.default_rng(12)
    th, w, al = rng.uniform(-9, 9, 300), rng.uniform(-25, 25, 300), rng.uniform(-60, 60, 300)
    table = ReactionTable(mech)
    exact = reaction_jacobian(mech, th, w, al)[1:]
    batch = table.jacobian_batch(th, w, al)
    for got, want in zip(batch, exact, strict=True):
        want = np.stack(want, -1)
        assert np.max(np.abs(got - want) / np.ptp(want, axis=0)) < 1e-5
    one = table.jacobian(float(th[0]), float(w[0]), float(al[0]))
    np.testing.assert_allclose(np.array(one), np.array([b[0] for b in batch]), rtol=1e-12)


def test_calibration_cholesky_and_solve_match_numpy():
    # The joint calibration's 4 x 4 factor and solves are written out by hand (the per-frame
    # path): checked against numpy on well and badly conditioned information matrices.
    from vsensor_env.sensors.kalman import _CAL_UPPER, _cholesky4, _solve4

    rng = np.random.default_rng(7)
    for scale in (1.0, 1e3, 1e6):
        g = rng.normal(size=(4, 4))
        a = g @ g.T + np.diag([25.0, 1.0, 1.0 / scale, 1.0]) * scale
        low = np.zeros((4, 4))
        low[np.tril_indices(4)] = _cholesky4([float(a[i, j]) for i, j in _CAL_UPPER])
        np.testing.assert_allclose(low, np.linalg.cholesky(a), rtol=1e-12, atol=1e-12 * scale)
        b = rng.normal(size=4)
        x = _solve4(_cholesky4([float(a[i, j]) for i, j in _CAL_UPPER]), b.tolist())
        np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-9)


def test_three_mode_mixing_is_the_general_mixing_written_out():
    # The built-in three-mode IMM mixes with _mix3 (written out); any other count with _mix.
    from vsensor_env.sensors.kalman import _mix, _mix3

    est = KalmanEstimator(MECH, frame_rate=FS)
    rng = np.random.default_rng(11)
    for _ in range(200):
        X = [rng.normal(size=9).tolist() for _ in range(3)]
        mu = rng.dirichlet(np.ones(3)).tolist()
        assert _mix3(est._into, est._noise_terms, X, mu) == _mix(est._into, est._noise_terms, X, mu)
    # The constant-speed mode pins its alpha: its blend has no acceleration moments.
    assert est._noise_terms[0][0] is False  # DEFAULT_MODES[0] is constant_speed
    _, _, _, al, _, _, p02, _, p12, p22, *_ = _mix(est._into, est._noise_terms, X, mu)[0]
    assert (al, p02, p12, p22) == (0.0, 0.0, 0.0, 0.0)


def test_noise_estimate_forgets_the_residuals_of_an_uncorrected_camera():
    """An oblique camera (measured = M true, M 15 % off the identity) on 0.04 mm noise: the
    first frames' residuals are millimetres under the nominal map. The noise estimate keeps
    what the corrected map leaves, so it comes down towards the noise, and the angle is not
    held back by a measurement noise taken tens of times too large (before: 0.36 mm and
    2.0e-3 rad; the prior's 1 mm still fades as 1/n, hence 0.12 mm here)."""
    n, sigma_mm = 1800, 0.04
    th, _, _ = _smooth_motion(n)
    m = np.array([[1.15, -0.06], [0.03, 0.85]])
    true = _clean(MECH, th)
    pts = np.concatenate([true[:, :2] @ m.T, true[:, 2:] @ m.T], axis=1)
    pts += _noise(np.random.default_rng(7), n, sigma_mm)
    est = KalmanEstimator(MECH, frame_rate=FS, calibrate=True)
    angle = []
    for row in pts:
        est.advance(row)
        angle.append(est.crank_state[0])
    np.testing.assert_allclose(est.plane_map, m, atol=1e-3)
    assert est.noise_std_mm < 0.15
    assert np.sqrt(np.mean((np.array(angle)[300:] - th[300:]) ** 2)) < 1e-3  # rad


def test_a_restart_keeps_the_noise_estimate_it_has_learned():
    """Lost for longer than the coast bound, the filter starts again from the data but keeps
    the camera correction: its noise is the a-posteriori one, not handed over afresh from the
    a-priori residuals of the uncorrected start (before: 9x the variance for the first
    frames, the angle 1.4x noisier for 0.5 s after the restart than before the loss)."""
    from vsensor_env.sensors.kalman import _NOISE_HANDOVER_S

    n = 2400
    th, _, _ = _smooth_motion(n)
    m = np.array([[1.15, -0.06], [0.03, 0.85]])
    true = _clean(MECH, th)
    pts = np.concatenate([true[:, :2] @ m.T, true[:, 2:] @ m.T], axis=1)
    pts += _noise(np.random.default_rng(7), n, 0.04)
    pts[1500:1580] = np.nan  # 1.33 s: beyond the 1 s coast bound
    est = KalmanEstimator(MECH, frame_rate=FS, calibrate=True)
    angle = []
    for k, row in enumerate(pts):
        est.advance(row)
        angle.append(np.nan if est.crank_state is None else est.crank_state[0])
        if k == 1580:  # the restart
            posterior = est._noise_sum / est._noise_dof
            assert est._start_up_noise(_NOISE_HANDOVER_S) == posterior
    err = (np.array(angle) - th + np.pi) % (2.0 * np.pi) - np.pi
    after, before = (np.sqrt(np.mean(err[a:b] ** 2)) for a, b in ((1582, 1612), (1400, 1500)))
    assert after < 1.15 * before, (after, before)
