"""A new mechanism is one new module plus its registration (docs/architecture.md).

:class:`EccentricCrank`, defined here and nowhere in the package, is a third linkage: a crank
disc turning about A that carries two pins, P1 and P2, with its own closed-form Newton-Euler
physics. Registered with ``register_linkage`` and nothing else, it runs through the generic
parts of the package unchanged: the closed form behind ``physics.joints``, the env (points and
pixels, speed and torque control, analytic physics), dataset generation, the sensors and their
contract, and machine files. The last test checks that the generic modules name no mechanism
of their own (link lengths, one mechanism's force names, a literal force count).
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pytest

from vsensor_env.datasets.generation import generate
from vsensor_env.machine import Machine, format_report, machine_report, write_machine
from vsensor_env.physics import joints
from vsensor_env.physics.linkage import Linkage, linkage_from_dict, register_linkage
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.checks import check_sensor
from vsensor_env.sensors.registry import make_sensor


@register_linkage
@dataclass(frozen=True)
class EccentricCrank:
    """A rigid crank disc turning about A (P0): the crank pin P1 at ``crank_length`` on the
    crank line, a second pin P2 at ``pin2_radius``, ``pin2_angle`` ahead of it; mass ``mass``
    with its centre ``com_distance`` from A, ``com_angle`` ahead of the crank line, and
    ``inertia`` about that centre. Its one reaction is the pivot's force on the disc."""

    type: ClassVar[str] = "test-eccentric-crank"
    marker_names: ClassVar[tuple[str, ...]] = ("P0", "P1", "P2")
    fixed_markers: ClassVar[tuple[str, ...]] = ("P0",)
    reaction_names: ClassVar[tuple[str, ...]] = ("F_xA", "F_yA")

    @staticmethod
    def _on_disc(radius: float, angle: float, theta: Any) -> np.ndarray:
        theta = np.asarray(theta, float)
        return np.stack([radius * np.cos(theta + angle), radius * np.sin(theta + angle)], -1)

    # Geometry [m, rad], and the kinematics it gives.
    crank_length: float = 0.08
    pin2_radius: float = 0.05
    pin2_angle: float = 2.0

    def joint_positions(self, crank_angle: Any) -> np.ndarray:
        th = np.asarray(crank_angle, float)
        pins = (self._on_disc(self.crank_length, 0.0, th),
                self._on_disc(self.pin2_radius, self.pin2_angle, th))  # fmt: skip
        return np.stack([np.zeros(th.shape + (2,)), *pins], -2)

    def joint_jacobian(self, crank_angle: Any) -> np.ndarray:
        th, q = np.asarray(crank_angle, float), 0.5 * math.pi  # d/dtheta turns a quarter
        pins = (self._on_disc(self.crank_length, q, th),
                self._on_disc(self.pin2_radius, self.pin2_angle + q, th))  # fmt: skip
        return np.stack([np.zeros(th.shape + (2,)), *pins], -2)

    # Inertia [kg, kg m^2; the centre of mass: m from A, rad ahead of the crank line], gravity,
    # and the Newton-Euler closed form they give.
    mass: float = 1.5
    inertia: float = 4e-3
    com_distance: float = 0.02
    com_angle: float = 0.5
    gravity: tuple[float, float] = (0.0, -9.81)

    def _centre(self, th, w, al):
        c = self._on_disc(self.com_distance, self.com_angle, th)
        t = self._on_disc(self.com_distance, self.com_angle + 0.5 * math.pi, th)
        return c, al[..., None] * t - (w * w)[..., None] * c

    def reactions(self, crank_angle, crank_speed, crank_acceleration) -> np.ndarray:
        th, w, al = np.broadcast_arrays(*map(np.asarray, (crank_angle, crank_speed,
                                                          crank_acceleration)))  # fmt: skip
        _, acc = self._centre(th, w, al)
        return self.mass * (acc - np.asarray(self.gravity))  # F_A + m g = m a

    def crank_torque(self, crank_angle, crank_speed, crank_acceleration) -> np.ndarray:
        th, w, al = np.broadcast_arrays(*map(np.asarray, (crank_angle, crank_speed,
                                                          crank_acceleration)))  # fmt: skip
        c, _ = self._centre(th, w, al)
        gx, gy = self.gravity
        # About A: tau + c x (m g) = I_A alpha.
        i_a = self.inertia + self.mass * self.com_distance**2
        return i_a * al - self.mass * (c[..., 0] * gy - c[..., 1] * gx)

    def swept_bounds(self) -> tuple[float, float, float, float]:
        r = max(self.crank_length, self.pin2_radius)
        return (-r, -r, r, r)

    def to_dict(self) -> dict[str, Any]:
        keys = ("crank_length", "pin2_radius", "pin2_angle", "mass", "inertia",
                "com_distance", "com_angle")  # fmt: skip
        return {"type": self.type, **{k: getattr(self, k) for k in keys},
                "gravity": list(self.gravity)}  # fmt: skip

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EccentricCrank:
        return cls(**{k: tuple(v) if isinstance(v, list) else v
                      for k, v in data.items() if k != "type"})  # fmt: skip


MECH = EccentricCrank()


def _energy(m: EccentricCrank, th, w):
    c = m._on_disc(m.com_distance, m.com_angle, th)
    kinetic = 0.5 * (m.inertia + m.mass * m.com_distance**2) * w * w
    return kinetic - m.mass * (c[..., 0] * m.gravity[0] + c[..., 1] * m.gravity[1])


def test_registered_and_closed_form_through_the_protocol():
    assert isinstance(MECH, Linkage)
    assert linkage_from_dict(MECH.to_dict()) == MECH
    # A motion theta(t): the reactions are m (a - g) of the centre of mass differentiated
    # twice, and the drive power is the rate of the mechanical energy (a second reference).
    t = np.linspace(0.0, 1.0, 20001)
    th, w, al = 0.3 + 5 * t + np.sin(3 * t), 5 + 3 * np.cos(3 * t), -9 * np.sin(3 * t)
    c = MECH._on_disc(MECH.com_distance, MECH.com_angle, th)
    acc = np.gradient(np.gradient(c, t, axis=0), t, axis=0)
    inner = slice(10, -10)
    forces = np.stack(joints.ground_reactions(MECH, th, w, al), -1)
    np.testing.assert_allclose(forces[inner], MECH.mass * (acc - MECH.gravity)[inner], atol=1e-5)
    power = MECH.crank_torque(th, w, al) * w
    np.testing.assert_allclose(power[inner], np.gradient(_energy(MECH, th, w), t)[inner],
                               atol=1e-5)  # fmt: skip
    # The joint path's derivative, the crank equation and forward dynamics, all derived.
    p1x, p1y, p2x, p2y, d1x, d1y, d2x, d2y = joints.joint_path(MECH, th)
    np.testing.assert_allclose(d2x[inner], (np.gradient(p2x, t) / w)[inner], atol=1e-8)
    assert isinstance(joints.joint_path(MECH, 0.4)[0], float)
    alpha, solved = joints.forward_dynamics(MECH, th, w, MECH.crank_torque(th, w, al))
    np.testing.assert_allclose(alpha, al, atol=1e-9)
    np.testing.assert_allclose(solved.reactions, forces, atol=1e-9)
    assert np.isnan(solved.joint_p1).all()  # no inner joints to report


def test_env_runs_it_in_points_pixels_speed_and_torque():
    env = gym.make("FourBarVision-v0", mechanism=MECH, physics="analytic",
                   render_mode="rgb_array")  # fmt: skip
    obs, info = env.reset(seed=0)
    for _ in range(5):
        obs, _, _, _, info = env.step(np.array([0.5]))
    angle, speed, accel = (info["crank"][k] for k in ("angle", "speed", "acceleration"))
    np.testing.assert_allclose(info["reactions"], MECH.reactions(angle, speed, accel), atol=1e-9)
    np.testing.assert_allclose(obs, 1000 * MECH.joint_positions(angle)[1:].ravel(), atol=1e-3)
    frame = env.render()
    u, v = np.round(info["points_px"][1]).astype(int)
    assert tuple(frame[v, u]) != tuple(frame[0, 0])  # the P1 marker is drawn
    env = gym.make("FourBarVision-v0", mechanism=MECH, physics="analytic", control="torque")
    env.reset(seed=1)
    _, _, _, _, info = env.step(np.array([0.8]))
    state = tuple(info["crank"][k] for k in ("angle", "speed", "acceleration"))
    np.testing.assert_allclose(info["reactions"], MECH.reactions(*state), atol=1e-6)
    with pytest.raises(ValueError, match="no pymunk model for linkage type 'test-eccentric"):
        gym.make("FourBarVision-v0", mechanism=MECH).reset(seed=0)


@pytest.fixture(scope="module")
def machine():
    return Machine.from_dict({"name": "disc", "mechanism": MECH.to_dict()})


@pytest.fixture(scope="module")
def run(machine):
    return generate(3, seed=0, seconds=3.5, machine=machine, physics="analytic", progress=False)


@pytest.mark.parametrize("name", ["multibody", "kalman"])
def test_sensors_pass_the_contract_on_it(name, machine, run, tmp_path):
    assert run["reactions"].shape[1] == 2
    sensor = make_sensor(name, machine=machine)
    check_sensor(sensor, run, other=FourBarMechanism(), tmp_path=tmp_path)
    est = sensor.predict_dataset(run)
    ok = np.isfinite(est).all(1)
    nrmse = np.sqrt(np.mean((est[ok] - run["reactions"][ok]) ** 2, 0)) / np.ptp(run["reactions"], 0)
    assert nrmse.max() < 0.05  # within 5 % on a Table-5-camera, 2 px run


def test_machine_file_round_trip_and_check(machine, tmp_path):
    path = write_machine(machine, tmp_path / "disc.toml")
    assert 'type = "test-eccentric-crank"' in path.read_text()
    back = Machine.from_file(path)
    assert back == machine and back.mechanism == MECH
    lines = format_report(machine_report(back))
    assert "linkage: test-eccentric-crank" in lines[1]
    assert any("F_xA" in line and "F_yA" in line and "F_xB" not in line for line in lines)
    bad = {"mechanism": {**MECH.to_dict(), "crank_lenght": 0.1}}
    with pytest.raises(ValueError, match="mechanism: .*crank_lenght"):
        Machine.from_dict(bad)


# ------------------------------------------------------------------ generic modules
ROOT = Path(__file__).resolve().parents[1]
#: The mechanism implementations: their own modules, and the four-bar's pymunk model class.
MECHANISM_MODULES = {
    "vsensor_env/physics/mechanism.py",
    "vsensor_env/physics/dynamics.py",
    "vsensor_env/physics/slider_crank.py",
    "vsensor_env/physics/slider_crank_simulation.py",
    "vsensor_env/machine/four_bar.py",
    "vsensor_env/machine/slider_crank.py",
    "vsensor_env/machine/schema.py",  # the machine-file reference: each type's key table
    "vsensor_env/benchmarks/slider_crank.py",  # the slider-crank's own verification
}
MECHANISM_CLASSES = {"FourBarSimulation"}
#: What still names a mechanism, and why: the list may only shrink (see the test).
KNOWN = {
    "zoo/base.py": "N_OUTPUTS: the width of checkpoints that do not record theirs (the zoo "
    "is a leaf library: a model's own width is n_outputs_, learned from y)",
}
LENGTHS = {"ground_length", "coupler_length", "rocker_length", "rod_length", "guide_angle",
           "guide_angle_deg", "guide_direction", "guide_normal", "slider_size", "slider_mass",
           "pin2_radius"}  # fmt: skip
#: Force names of one mechanism only (F_xA, F_yA are every crank pivot's).
OWN_FORCES = {"F_xB", "F_yB", "F_N"}


def mechanism_names(source: str) -> list[tuple[int, str]]:
    """``(line, what)`` for each place ``source`` names one mechanism: a link length or guide
    attribute, keyword, parameter or string; one mechanism's force name in a string; a force
    count written as a number (``N_FORCES = 4``); a ``(..., 4)`` array assigned to forces.
    Docstrings and comments do not count; the classes in MECHANISM_CLASSES are skipped."""
    tree = ast.parse(source)
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef) and node.name in MECHANISM_CLASSES:
            skip.update(id(n) for n in ast.walk(node))
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr):
            if isinstance(body[0].value, ast.Constant):  # a docstring
                skip.add(id(body[0].value))
    hits = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        name = (getattr(node, "attr", None) if isinstance(node, ast.Attribute)
                else getattr(node, "arg", None))  # fmt: skip
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            if node.value in LENGTHS or node.value.removesuffix("_N") in OWN_FORCES:
                hits.append((node.lineno, repr(node.value)))
        elif name in LENGTHS:
            hits.append((node.lineno, name))
        elif isinstance(node, ast.Assign) and len(node.targets) == 1:
            target = node.targets[0]
            label = target.id if isinstance(target, ast.Name) else getattr(target, "attr", "")
            value = node.value
            if (label.startswith("N_") and label[2:] in ("FORCES", "OUTPUTS", "REACTIONS")
                    and isinstance(value, ast.Constant)):  # fmt: skip
                hits.append((node.lineno, f"{label} = {value.value!r}"))
            forces = "force" in label.lower() or "reaction" in label.lower()
            if forces and isinstance(value, ast.Call) and any(_ends_in_4(a) for a in value.args):
                hits.append((node.lineno, f"{label}: a (..., 4) array"))
    return sorted(hits)


def _ends_in_4(node: ast.AST) -> bool:
    return (isinstance(node, ast.Tuple) and bool(node.elts) and isinstance(node.elts[-1],
            ast.Constant) and node.elts[-1].value == 4)  # fmt: skip


def test_the_scanner_finds_what_it_should():
    code = '''
"""Docstring naming coupler_length and F_xB is fine."""
N_FORCES = 4
def f(mech, rod_length):  # a comment on ground_length is fine
    forces = np.zeros((n, 4))
    points = np.zeros((n, 4))
    return mech.coupler_length, dict(ground_length=1), "F_yB_N", g(guide_angle=0)
'''
    found = mechanism_names(code)
    assert found == sorted([(3, "N_FORCES = 4"), (4, "rod_length"), (5, "forces: a (..., 4) array"),
                            (7, "coupler_length"), (7, "ground_length"), (7, "'F_yB_N'"),
                            (7, "guide_angle")])  # fmt: skip


def test_generic_modules_name_no_mechanism():
    found = {}
    for path in sorted([*ROOT.glob("vsensor_env/**/*.py"), *ROOT.glob("zoo/**/*.py")]):
        rel = path.relative_to(ROOT).as_posix()
        if rel not in MECHANISM_MODULES:
            hits = mechanism_names(path.read_text(encoding="utf-8"))
            if hits:
                found[rel] = hits
    new = {k: v for k, v in found.items() if k not in KNOWN}
    assert not new, (
        "these modules name one mechanism (put it behind the linkage protocol, "
        f"physics/linkage.py): {new}"
    )
    assert not set(KNOWN) - set(found), f"no longer naming a mechanism: {set(KNOWN) - set(found)}"
