"""A machine file: one plant's four-bar linkage, its camera and its markers, described once.

Every command that simulates or estimates takes ``--machine machine.toml``, and the env takes
``gym.make("FourBarVision-v0", machine="machine.toml")``. ``vsensor init`` writes a commented
template with the defaults (it loads back to exactly the default env), ``vsensor check``
validates a file and says what it describes, and ``vsensor calibrate-camera`` writes a measured
lens into it. The whole workflow is in ``docs/your_machine.md``.

The file is TOML (read with ``tomllib``), or JSON with the same structure. Its tables:

* ``[mechanism]``: ``type`` (``"four-bar"``, the default, or ``"slider-crank"``), then the
  type's own keys (:mod:`~vsensor_env.machine.sections`): a four-bar's four lengths [m],
  ``branch``, ``gravity``, the pivots, and EITHER ``masses``, ``inertias`` and
  ``com_fractions`` OR ``[mechanism.bars]`` (``section``, ``density``), from which
  :func:`~vsensor_env.physics.mechanism.uniform_bar` derives them; a slider-crank's crank,
  rod, offset, guide angle and slider (:mod:`~vsensor_env.machine.slider_crank`); another
  registered linkage's ``to_dict()`` keys;
* ``[camera]``: ``model`` (orthographic | pinhole), ``width``, ``height`` [px],
  ``frame_rate`` [Hz], ``afov_deg``, the pinhole ``focal_px`` and ``principal_px`` (OpenCV's
  convention, pixel centres at integers), ``[camera.distortion]`` (OpenCV's ``k1, k2, p1, p2,
  k3``), ``[camera.pose]`` (the paper's Table 1 parameters, mm and deg) and, once calibrated,
  ``[camera.calibration]`` (what ``vsensor calibrate-camera`` measured);
* ``[drive]``: the crank-speed command range [rev/s];
* ``[markers]``: the P0, P1, P2 marker colours.

:data:`SCHEMA` lists every key with what it allows. A key that is not in it is an error
(nothing is dropped silently), and every error names the key and the allowed values.

Modules: :mod:`~vsensor_env.machine.schema` (keys and checks),
:mod:`~vsensor_env.machine.description` (:class:`Machine`), :mod:`~vsensor_env.machine.files`
(read and write), :mod:`~vsensor_env.machine.report` (``vsensor check``'s figures, preview),
:mod:`~vsensor_env.machine.sections` with :mod:`~vsensor_env.machine.four_bar` and
:mod:`~vsensor_env.machine.slider_crank` (each type's ``[mechanism]``).
"""

from __future__ import annotations

from vsensor_env.machine.description import (
    Machine,
    as_machine,
    grashof_class,
    sensor_machine_warning,
)
from vsensor_env.machine.files import machine_toml, read_machine_data, write_machine
from vsensor_env.machine.report import format_report, machine_report, render_preview
from vsensor_env.machine.schema import (
    CAMERA_DEFAULTS,
    DRIVE_DEFAULTS,
    FORMAT,
    FORMAT_VERSION,
    SCHEMA,
    MachineFileError,
)

__all__ = [
    "CAMERA_DEFAULTS",
    "DRIVE_DEFAULTS",
    "FORMAT",
    "FORMAT_VERSION",
    "SCHEMA",
    "Machine",
    "MachineFileError",
    "as_machine",
    "format_report",
    "grashof_class",
    "machine_report",
    "machine_toml",
    "read_machine_data",
    "render_preview",
    "sensor_machine_warning",
    "write_machine",
]
