"""Simulated Xsens IMUs: clean readout from MuJoCo's sensors and an MTw-like error model.

Frames and conventions (:mod:`totalcap.sim.core.conventions`): metres, seconds, radians, Z-up world,
quaternions **w x y z**, rotation matrices act on column vectors.

* **Sensor frame** S: the frame of the MuJoCo site ``imu_<sensor>`` (nominal mount),
  turned by the sensor's mounting misalignment and its soft-tissue rotation when the
  error model is on.
* **Xsens global frame** G: Z up, X toward *magnetic* north (the MTw's own reference).
  The world -> G rotation ``R_gw`` is a rotation about Z by the sequence's heading
  ``psi`` (``ImuErrorModel.global_heading_deg``; drawn uniformly per sequence when
  ``None``, in every preset, so even clean data exercise ``calib_imu_ref``).
  Magnetic north in the world is ``R_gw.T @ [1, 0, 0]``.
* **Magnetic field**: in G the Earth field is ``[cos(dip), 0, -sin(dip)]`` (pointing
  down into the ground in the northern hemisphere), in units of its own magnitude, so
  an undisturbed noiseless magnetometer reads ``|mag| = 1`` (Xsens' "a.u. normalised
  to the Earth field"). Disturbances change the magnitude; that is information.

What a frame holds (:class:`ImuFrame`, ``S`` sensors in :attr:`ImuSimulator.sensors`
order — the 13 TotalCapture sensors for the default humanoid):
``quat (S, 4)`` sensor -> G, ``acc (S, 3)`` m/s² specific force in S with gravity
included (+9.81 along the up axis at rest: MuJoCo's accelerometer after ``mj_inverse``
with finite-difference ``qacc``), ``gyro (S, 3)`` rad/s in S, ``mag (S, 3)`` in S,
``valid (S,)`` False where the packet was lost (then the other arrays repeat that
sensor's previous sample, which is what a lost packet looks like in a ``.sensors`` file
written from a held stream).

The error model (:class:`ImuErrorModel`) is applied in this order, per frame::

    physical sensor = nominal site  ∘ mounting misalignment  ∘ soft-tissue wobble
                      (+ magnetic disturbance from dipoles under the floor)
    -> causal delay by the sequence's time offset (interpolated; slerp for the quaternion)
    -> sensor errors: white noise, bias random walk, constant bias (acc, gyro), white noise (mag),
       orientation error of the onboard fusion (tilt, heading offset + drift, heading pulled
       by the magnetic disturbance)
    -> saturation: each acc / gyro axis clipped to the sensor's range (MTw: ±160 m/s², ±2000 °/s)
    -> packet loss (sample and hold)

Calibration (:meth:`ImuSimulator.calibration`) follows FORMATS.md:
``R_bone_vicon = R_ref @ R_imu @ R_ib.T`` with ``R_bone_vicon = ZUP_TO_YUP @ R_bone_world
@ YUP_TO_ZUP`` (rest pose = identity). ``R_bone_world`` is the orientation of the MuJoCo body
that carries the site, which for :mod:`totalcap.sim.studio.humanoid` is the skeleton's world-aligned joint
frame (checked against the skeleton's FK in ``tests/sim/test_imu.py``). See the method for
how it is estimated.

Approximations, all far below the modelled noise: the soft-tissue rotation's rate is taken
as the derivative of its (few-degree) rotation vector, its translation adds only its own
relative acceleration (no Coriolis / centripetal terms of the millimetre offset), and the
angular acceleration driving it is a backward difference of the site's gyro.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, field, replace

import mujoco
import numpy as np
import scipy.linalg

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.topology import TC_SENSORS

SENSOR_KINDS = ("acc", "gyro", "quat", "mag")
"""The four MuJoCo sensors per IMU site, named ``<sensor>_<kind>``."""


# ---------------------------------------------------------------------------
# Continuous densities -> per-sample standard deviations
# ---------------------------------------------------------------------------
def discrete_std(white_density: float, walk_density: float, fps: float) -> tuple[float, float]:
    """Per-sample standard deviations at ``fps`` Hz from continuous noise densities.

    Args:
        white_density: one-sided white-noise density ``n`` (unit/√Hz). The MTw outputs
            samples from its strapdown integration (SDI, MTw Awinda manual MW0502P), i.e.
            the mean of the signal over one output interval ``1/fps``; the mean of white
            noise with one-sided PSD ``n²`` over ``Δt`` has variance ``n² / (2 Δt)``, so
            ``σ_white = n · sqrt(fps / 2)``.
        walk_density: random-walk density ``k`` (unit/√s, e.g. a bias random walk):
            increment std per sample ``σ_walk = k · sqrt(1 / fps)``.
        fps: output rate, Hz.

    Returns:
        ``(σ_white, σ_walk)`` in the densities' units.
    """
    return white_density * math.sqrt(fps / 2.0), walk_density / math.sqrt(fps)


_UG = 9.81e-6  # one micro-g in m/s²
_DEG = math.pi / 180.0


def _default_soft_tissue() -> dict:
    # sensor -> (translational, rotational) natural frequency of the wobbling tissue, Hz.
    # Lower = softer = larger artifact: thighs and upper arms move most (Leardini et al.,
    # Gait & Posture 21, 2005, "soft tissue artifact": thigh STA up to 2-3 cm and several
    # degrees, shank and bony landmarks much less). Unknown sensor names use 'default'.
    return {
        "L_UpLeg": (6.0, 3.0), "R_UpLeg": (6.0, 3.0), "L_UpArm": (6.0, 3.0), "R_UpArm": (6.0, 3.0),
        "L_LowLeg": (9.0, 5.0), "R_LowLeg": (9.0, 5.0), "L_LowArm": (9.0, 5.0), "R_LowArm": (9.0, 5.0),
        "Pelvis": (10.0, 6.0), "Sternum": (12.0, 8.0), "Head": (15.0, 10.0),
        "L_Foot": (15.0, 10.0), "R_Foot": (15.0, 10.0), "default": (10.0, 6.0),
    }


@dataclass(frozen=True)
class ImuErrorModel:
    """Every parameter of the simulated Xsens error model, with its default and its source.

    The defaults are the ``'xsens'`` preset: an Xsens MTw Awinda as used in the
    TotalCapture studio. Datasheet values are from the MTw Awinda user manual (MW0502P,
    rev. L, 2018, "Sensor specifications") and the MTi 1-series datasheet for terms the
    MTw manual does not give; they are quoted as recalled by the author and are
    datasheet-class magnitudes, not a particular unit's calibration certificate. Noise
    densities are continuous and converted to per-sample stds by :func:`discrete_std`.
    """

    # -- frames ------------------------------------------------------------
    global_heading_deg: float | None = None
    """World -> Xsens global heading (rotation about Z), degrees; ``None``: uniform in [0, 360) per sequence."""
    mag_dip_deg: float = 66.4
    """Magnetic inclination, degrees, positive down: Guildford UK (the TotalCapture studio), WMM-2015."""
    earth_field_gauss: float = 0.49
    """Earth field intensity at Guildford (WMM-2015), gauss; converts the magnetometer density below."""

    # -- accelerometer -------------------------------------------------------
    acc_noise_ug: float = 200.0
    """White noise density, µg/√Hz (MTw Awinda: 200 µg/√Hz)."""
    acc_bias_rw_ug: float = 4.0
    """Bias random walk, µg/√s: the in-run bias stability (MTw Awinda: 40 µg) reached over ~100 s, 40/√100."""
    acc_bias_mps2: float = 0.03
    """Constant bias per sequence and axis (std), m/s²: residual turn-on bias (MTi 1-series: ~0.03 m/s² class)."""

    # -- gyroscope -----------------------------------------------------------
    gyro_noise_dps: float = 0.01
    """White noise density, °/s/√Hz (MTw Awinda: 0.01 °/s/√Hz)."""
    gyro_bias_rw_dps: float = 2.8e-4
    """Bias random walk, °/s/√s: in-run bias stability 10 °/h = 0.0028 °/s (MTw Awinda) reached over ~100 s."""
    gyro_bias_dps: float = 0.2
    """Constant bias per sequence and axis (std), °/s: turn-on bias repeatability (MTi 1-series: 0.2 °/s)."""

    # -- range (saturation) --------------------------------------------------
    acc_range_mps2: float = 160.0
    """Full scale of each accelerometer axis, m/s² (MTw Awinda: ±160 m/s²): a reading beyond it is clipped."""
    gyro_range_dps: float = 2000.0
    """Full scale of each gyroscope axis, °/s (MTw Awinda: ±2000 °/s): a reading beyond it is clipped."""

    # -- magnetometer --------------------------------------------------------
    mag_noise_mgauss: float = 0.2
    """White noise density, mG/√Hz (MTw Awinda: 0.2 mG/√Hz); divided by ``earth_field_gauss``."""
    mag_disturbance: float = 0.05
    """Disturbance right above a floor dipole at z = 0, in Earth-field units. Steel in floors
    dominates indoor disturbances and decays with height (de Vries et al., "Magnetic
    distortion in motion labs", J. Biomech. 2009); the field of ``mag_dipoles`` dipoles
    ``mag_dipole_depth_m`` below the floor falls as ``(d / (d + h))³`` with height ``h``."""
    mag_dipoles: int = 6
    """Number of disturbing dipoles under the floor, placed uniformly in ±``mag_area_m`` (x, y)."""
    mag_dipole_depth_m: float = 0.3
    """Depth of the dipoles below z = 0, m."""
    mag_area_m: float = 3.0
    """Half-width of the square where dipoles lie, m (the capture volume is ~4 x 4 m)."""

    # -- orientation of the onboard fusion (XKF3hm) --------------------------
    ori_tilt_deg: float = 0.5
    """Roll/pitch error std, degrees (MTw Awinda: 0.5° static roll/pitch), a Gauss-Markov process ..."""
    ori_tilt_tau_s: float = 10.0
    """... with this correlation time, s (slow: the filter's gravity reference drifts slowly)."""
    ori_heading_deg: float = 1.0
    """Heading error at start per sensor (std), degrees (MTw Awinda: 1° static heading)."""
    ori_heading_drift_deg: float = 0.05
    """Heading random walk, °/√s (1.2° after 10 min: the 1.5° dynamic heading spec over a session)."""
    mag_heading_gain: float = 0.5
    """Fraction of the magnetic heading disturbance the fusion follows (<1: disturbance rejection) ..."""
    mag_heading_tau_s: float = 4.0
    """... through a first-order low pass of this time constant, s."""

    # -- mounting and soft tissue ---------------------------------------------
    mount_misalign_deg: float = 5.0
    """Per-axis std of the fixed rotation between the true sensor and the nominal site, degrees:
    hand-strapped sensors are off by several degrees (IMU-to-segment calibration literature)."""
    soft_tissue_scale: float = 1.0
    """Gain of the wobbling-tissue model (0 disables it). Per sensor a damped oscillator
    (``soft_tissue_damping``) at the natural frequencies in ``soft_tissue_hz`` is driven by
    the site's specific force (translation, relative to the bone) and angular acceleration
    (rotation): ``x'' + 2ζω x' + ω² x = -scale · u`` (a wobbling mass; Pain & Challis,
    J. Biomech. 2001). At rest it settles to a static sag and reads nothing."""
    soft_tissue_damping: float = 0.5
    """Damping ratio ζ of the wobbling tissue."""
    soft_tissue_hz: dict = field(default_factory=_default_soft_tissue)
    """sensor -> (translational, rotational) natural frequency, Hz; key 'default' for others."""

    # -- transport -------------------------------------------------------------
    packet_loss: float = 0.002
    """Stationary fraction of lost samples per sensor (Awinda retransmits, so losses are rare
    in range: MW0502P). Gilbert-Elliott bursts ..."""
    packet_loss_burst: float = 2.0
    """... of this mean length, frames."""
    time_offset_s: tuple = (0.0, 0.02)
    """IMU lag behind the cameras, s, uniform in this range per sequence (0-3 frames of lag
    are common in TotalCapture, FORMATS.md)."""

    # -- calibration -------------------------------------------------------------
    calib_seconds: float = 1.0
    """Length of the calibration window at the start of the sequence (the T-pose hold), s."""
    calib_pose: str = "tpose"
    """'tpose': the calibration assumes the nominal T-pose (every bone at rest, facing the root's
    heading); 'vicon': it uses the true bone orientations (a mocap-aided calibration)."""

    def __post_init__(self):
        if self.calib_pose not in ("tpose", "vicon"):
            raise ValueError(f"calib_pose must be 'tpose' or 'vicon', got {self.calib_pose!r}")
        if not 0.0 <= self.packet_loss < 1.0 or self.packet_loss_burst < 1.0:
            raise ValueError("packet_loss must be in [0, 1) and packet_loss_burst >= 1 frame")
        if not (self.acc_range_mps2 > 0 and self.gyro_range_dps > 0):
            raise ValueError(f"acc_range_mps2 and gyro_range_dps must be positive, got {self.acc_range_mps2}, "
                             f"{self.gyro_range_dps}")
        lo, hi = self.time_offset_s
        if not 0.0 <= lo <= hi:
            raise ValueError(f"time_offset_s must be 0 <= lo <= hi, got {self.time_offset_s}")

    def scaled(self, factor: float) -> "ImuErrorModel":
        """This model with every error magnitude (:data:`IMU_ERROR_FIELDS`: white noise, bias walk
        and constant bias densities/stds, magnetic disturbance, orientation errors, mounting
        misalignment, soft-tissue gain, packet loss, time-offset range) times ``factor`` (>= 0);
        the packet-loss fraction is capped at :data:`MAX_PACKET_LOSS`. ``factor=0`` zeroes every
        error the ``'none'`` preset zeroes, but keeps this model's calibration procedure."""
        if not factor >= 0:
            raise ValueError(f"IMU error scale must be >= 0, got {factor}")
        vals = {}
        for name in IMU_ERROR_FIELDS:
            v = getattr(self, name)
            vals[name] = tuple(float(x) * factor for x in v) if isinstance(v, tuple) else float(v) * factor
        vals["packet_loss"] = min(vals["packet_loss"], MAX_PACKET_LOSS)
        return replace(self, **vals)


IMU_ERROR_FIELDS = ("acc_noise_ug", "acc_bias_rw_ug", "acc_bias_mps2", "gyro_noise_dps", "gyro_bias_rw_dps",
                    "gyro_bias_dps", "mag_noise_mgauss", "mag_disturbance", "ori_tilt_deg", "ori_heading_deg",
                    "ori_heading_drift_deg", "mount_misalign_deg", "soft_tissue_scale", "packet_loss",
                    "time_offset_s")
"""The :class:`ImuErrorModel` fields that are error magnitudes (what :meth:`ImuErrorModel.scaled`
scales); the others (frames, field geometry, time constants, the fraction of a disturbance the
fusion follows, burst length, the calibration procedure) describe the sensor and the studio."""
MAX_PACKET_LOSS = 0.5
"""The cap on a scaled model's packet-loss fraction."""


def _harsh() -> ImuErrorModel:
    # about three times the 'xsens' values; a steel floor, no disturbance rejection, a lossy radio
    return replace(
        ImuErrorModel(), acc_noise_ug=600.0, acc_bias_rw_ug=12.0, acc_bias_mps2=0.1,
        gyro_noise_dps=0.03, gyro_bias_rw_dps=8.4e-4, gyro_bias_dps=0.5,
        mag_noise_mgauss=0.6, mag_disturbance=0.3, mag_heading_gain=1.0,
        ori_tilt_deg=1.5, ori_heading_deg=3.0, ori_heading_drift_deg=0.2, mount_misalign_deg=10.0,
        soft_tissue_scale=2.0, packet_loss=0.02, packet_loss_burst=8.0, time_offset_s=(0.0, 0.05))


IMU_PRESETS: dict[str, ImuErrorModel] = {
    "none": ImuErrorModel(
        acc_noise_ug=0.0, acc_bias_rw_ug=0.0, acc_bias_mps2=0.0, gyro_noise_dps=0.0, gyro_bias_rw_dps=0.0,
        gyro_bias_dps=0.0, mag_noise_mgauss=0.0, mag_disturbance=0.0, ori_tilt_deg=0.0, ori_heading_deg=0.0,
        ori_heading_drift_deg=0.0, mag_heading_gain=0.0, mount_misalign_deg=0.0, soft_tissue_scale=0.0,
        packet_loss=0.0, time_offset_s=(0.0, 0.0), calib_pose="vicon"),
    "xsens": ImuErrorModel(),
    "harsh": _harsh(),
}
"""'none': exact readings, exact calibration (heading still random); 'xsens': MTw Awinda
datasheet values; 'harsh': about three times worse, strong floor disturbance, lossy radio."""


PRESET_FORMAT = "totalcap-imu-noise/1"
"""``format`` of a preset file (:func:`read_imu_preset`, :func:`imu_preset_json`)."""


def imu_preset_json(em: ImuErrorModel, **extra) -> dict:
    """A preset file's content: ``{"format", "error_model": {field: value}, **extra}`` (JSON-ready;
    ``extra`` holds free-form provenance such as what a fit measured)."""
    d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(em).items()}
    d["soft_tissue_hz"] = {k: list(v) for k, v in em.soft_tissue_hz.items()}
    return {"format": PRESET_FORMAT, "error_model": d, **extra}


def _preset_field(path, name: str, v, default):
    """One ``error_model`` field of a preset file, checked against the type of its default."""
    from totalcap.sim.core.errors import FormatError
    from totalcap.sim.formats import text as tx

    where = f"preset field 'error_model.{name}'"
    if name == "calib_pose":
        if v not in ("tpose", "vicon"):
            raise FormatError(path, None, f"{where}: expected 'tpose' or 'vicon', got {v!r}")
        return v
    if name == "global_heading_deg" and v is None:
        return None
    if name == "time_offset_s":
        if not (isinstance(v, list) and len(v) == 2):
            raise FormatError(path, None, f"{where}: expected [lo, hi] seconds, got {v!r}")
        return tuple(tx.json_number({"v": x}, "v", path, where, 0.0, 10.0) for x in v)
    if name == "soft_tissue_hz":
        if not isinstance(v, dict) or "default" not in v:
            raise FormatError(path, None, f"{where}: expected {{sensor: [f_translation, f_rotation]}} with 'default'")
        out = {}
        for k, f in v.items():
            if not (isinstance(f, list) and len(f) == 2):
                raise FormatError(path, None, f"{where}.{k}: expected [f_translation, f_rotation] Hz, got {f!r}")
            out[str(k)] = tuple(tx.json_number({"v": x}, "v", path, f"{where}.{k}", 0.1, 1000.0) for x in f)
        return out
    if isinstance(default, int) and not isinstance(default, bool):
        return int(tx.json_number({"v": v}, "v", path, where, 0, 1000))
    lo = -360.0 if name == "global_heading_deg" else 0.0
    return tx.json_number({"v": v}, "v", path, where, lo, 1e6)


def read_imu_preset(path) -> ImuErrorModel:
    """An :class:`ImuErrorModel` from a preset JSON file (``totalcap fidelity --fit`` writes one).

    The file is ``{"format": "totalcap-imu-noise/1", "error_model": {field: value, ...}, ...}``;
    fields left out keep the ``'xsens'`` defaults, other top-level keys are provenance. Every
    problem (bad JSON, an unknown field, a value of the wrong type or out of range) is a
    :class:`~totalcap.sim.core.errors.FormatError` naming the field.
    """
    from dataclasses import fields

    from totalcap.sim.core.errors import FormatError
    from totalcap.sim.formats import text as tx

    doc = tx.read_json(path, "IMU noise preset")
    if not isinstance(doc, dict) or doc.get("format") != PRESET_FORMAT or not isinstance(doc.get("error_model"), dict):
        raise FormatError(path, None, f"IMU noise preset: expected a JSON object with \"format\": \"{PRESET_FORMAT}\" "
                                      "and an \"error_model\" object")
    base = ImuErrorModel()
    known = {f.name for f in fields(ImuErrorModel)}
    unknown = sorted(set(doc["error_model"]) - known)
    if unknown:
        raise FormatError(path, None, f"preset: unknown error_model field(s) {unknown}")
    vals = {k: _preset_field(path, k, v, getattr(base, k)) for k, v in doc["error_model"].items()}
    try:
        return replace(base, **vals)
    except ValueError as e:
        raise FormatError(path, None, f"preset: {e}") from None


# ---------------------------------------------------------------------------
# Frames and clean readout
# ---------------------------------------------------------------------------
@dataclass
class ImuFrame:
    """One IMU sample of every sensor (``S`` sensors, :attr:`ImuSimulator.sensors` order).

    Attributes:
        quat: ``(S, 4)`` w x y z, sensor -> Xsens global (Z up, X magnetic north).
        acc: ``(S, 3)`` m/s², specific force in the sensor frame, gravity included.
        gyro: ``(S, 3)`` rad/s, angular rate in the sensor frame.
        mag: ``(S, 3)`` magnetic field in the sensor frame, Earth-field units (|B| = 1 undisturbed).
        valid: ``(S,)`` bool, False where the packet was lost (the sample repeats the previous one).
    """

    quat: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray
    valid: np.ndarray


def sensor_order(humanoid) -> tuple[str, ...]:
    """The sensors of ``humanoid.site_ids``: the TotalCapture ones in file order, then any others."""
    names = list(humanoid.site_ids)
    return tuple([s for s in TC_SENSORS if s in names] + [s for s in names if s not in TC_SENSORS])


def earth_field_global(dip_deg: float) -> np.ndarray:
    """The Earth field in the Xsens global frame (Z up, X north), unit norm: ``[cos dip, 0, -sin dip]``."""
    d = math.radians(dip_deg)
    return np.array([math.cos(d), 0.0, -math.sin(d)])


def heading_quat(psi: float) -> np.ndarray:
    """World -> Xsens global rotation (w x y z) for heading ``psi`` radians (about +Z)."""
    return cv.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), np.asarray(psi, float))


class _Readout:
    """Addresses of the IMU sensors of a humanoid (anything with ``.model``, ``.site_ids``, ``.sensor_adr``)."""

    def __init__(self, humanoid):
        self.model = humanoid.model
        self.sensors = sensor_order(humanoid)
        self.site = np.array([humanoid.site_ids[s] for s in self.sensors], dtype=int)
        self.body = self.model.site_bodyid[self.site].astype(int)
        adr = humanoid.sensor_adr
        for s in self.sensors:
            for k in ("acc", "gyro", "quat"):
                if (s, k) not in adr:
                    raise KeyError(f"humanoid has no '{s}_{k}' sensor (sensor_adr key {(s, k)!r})")
        self.idx = {k: np.concatenate([np.arange(adr[(s, k)].start, adr[(s, k)].stop) for s in self.sensors])
                    for k in ("acc", "gyro", "quat")}

    def read(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Site readings: acc (S,3) m/s², gyro (S,3) rad/s in the site frame, quat (S,4) site->world, pos (S,3) m."""
        sd = data.sensordata
        S = len(self.sensors)
        return (sd[self.idx["acc"]].reshape(S, 3).copy(), sd[self.idx["gyro"]].reshape(S, 3).copy(),
                cv.quat_normalize(sd[self.idx["quat"]].reshape(S, 4)), data.site_xpos[self.site].copy())


def read_clean(humanoid, data: mujoco.MjData, heading: float = 0.0, mag_dip_deg: float = 66.4) -> ImuFrame:
    """Noise-free IMU frame from MuJoCo's sensors (call after ``mj_inverse`` with a finite-difference ``qacc``).

    Args:
        humanoid: ``.model``, ``.site_ids {sensor: site id}``, ``.sensor_adr {(sensor, kind): slice}``
            (kinds 'acc' accelerometer, 'gyro', 'quat' framequat of the site; see :mod:`totalcap.sim.studio.humanoid`).
        data: the MjData after ``mj_inverse``.
        heading: world -> Xsens-global heading, radians (rotation about Z).
        mag_dip_deg: magnetic inclination, degrees.

    Returns:
        :class:`ImuFrame` with ``quat`` sensor -> Xsens global, ``acc`` specific force (gravity
        included), ``gyro``, and ``mag = R_siteᵀ · B_world`` computed from the site orientation
        (unit Earth field; MuJoCo's magnetometer would need ``opt.magnetic`` set to the same
        field, which the humanoid builder does not know).
    """
    ro = _Readout(humanoid)
    acc, gyro, q_w, _ = ro.read(data)
    q_gw = heading_quat(heading)
    b_world = cv.quat_rotate(cv.quat_conj(q_gw), earth_field_global(mag_dip_deg))
    return ImuFrame(quat=cv.quat_mul(q_gw, q_w), acc=acc, gyro=gyro,
                    mag=cv.quat_rotate(cv.quat_conj(q_w), b_world), valid=np.ones(len(ro.sensors), bool))


# ---------------------------------------------------------------------------
# The simulator
# ---------------------------------------------------------------------------
def _oscillator(f_hz: np.ndarray, zeta: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``x'' + 2ζω x' + ω² x = -u`` per row of ``f_hz (S,)``.

    Returns ``Phi (S, 2, 2)`` and ``Gam (S, 2)`` with ``[x, v]_{k+1} = Phi [x, v]_k + Gam u_k``.
    """
    Phi = np.empty((len(f_hz), 2, 2))
    Gam = np.empty((len(f_hz), 2))
    done: dict[float, np.ndarray] = {}
    for i, f in enumerate(f_hz):
        if f not in done:
            w = 2 * math.pi * f
            M = np.zeros((3, 3))
            M[:2, :2] = [[0.0, 1.0], [-w * w, -2 * zeta * w]]
            M[:2, 2] = [0.0, -1.0]
            done[f] = scipy.linalg.expm(M * dt)
        Phi[i], Gam[i] = done[f][:2, :2], done[f][:2, 2]
    return Phi, Gam


def _yaw(R: np.ndarray) -> np.ndarray:
    """Heading (radians) of the body +X axis of rotations ``R (..., 3, 3)`` projected on the ground."""
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


class ImuSimulator:
    """Streaming, stateful IMU simulator for one sequence (memory flat in sequence length).

    ``ImuSimulator(humanoid, error_model, rng, fps=60.0)`` (``error_model`` an
    :class:`ImuErrorModel` or a key of :data:`IMU_PRESETS`; ``humanoid`` anything with
    ``.model``, ``.site_ids`` and ``.sensor_adr`` like :class:`totalcap.sim.studio.humanoid.Humanoid` or
    :class:`SensorRig`), then per frame after ``mj_inverse``: ``frame = sim.step(data)``. All randomness comes from ``rng``
    (split into independent streams per error source, so switching one source off
    leaves the others' draws unchanged); the same seed gives identical arrays.

    Attributes:
        sensors: sensor names, the row order of every array.
        lost_frames: list of ``(frame index, sensor name)`` of the lost samples so far.
        heading: world -> Xsens-global heading of this sequence, radians.
        time_offset: IMU lag behind the cameras, s.
    """

    def __init__(self, humanoid, error_model: ImuErrorModel | str, rng: np.random.Generator, fps: float = 60.0):
        em = IMU_PRESETS[error_model] if isinstance(error_model, str) else error_model
        self.em = em
        self.fps = float(fps)
        self.dt = 1.0 / self.fps
        self._ro = _Readout(humanoid)
        self.sensors = self._ro.sensors
        S = len(self.sensors)
        r_head, r_mount, r_bias, r_mag, r_time, r_noise, r_ori, r_loss = rng.spawn(8)
        self._r_noise, self._r_ori, self._r_loss = r_noise, r_ori, r_loss
        self._draw_constants(S, r_head, r_mount, r_bias, r_mag, r_time, r_ori)
        self._sample_stds()
        self._init_soft_tissue()
        self._init_stream(S)

    def _draw_constants(self, S: int, r_head, r_mount, r_bias, r_mag, r_time, r_ori) -> None:
        """The per-sequence constants (each drawn from its own generator): the global heading,
        mounting misalignments, biases, initial orientation errors, the floor's magnetic dipoles and
        the time offset."""
        em = self.em
        self.heading = (math.radians(em.global_heading_deg) if em.global_heading_deg is not None
                        else float(r_head.uniform(0.0, 2 * math.pi)))
        self._q_gw = heading_quat(self.heading)
        self._b_world = cv.quat_rotate(cv.quat_conj(self._q_gw), earth_field_global(em.mag_dip_deg))
        self._q_mis = cv.rotvec_to_quat(r_mount.normal(0.0, math.radians(em.mount_misalign_deg), (S, 3)))
        self._acc_bias = r_bias.normal(0.0, em.acc_bias_mps2, (S, 3))
        self._gyro_bias = r_bias.normal(0.0, math.radians(em.gyro_bias_dps), (S, 3))
        self._heading0 = r_ori.normal(0.0, math.radians(em.ori_heading_deg), S)
        self._tilt = r_ori.normal(0.0, math.radians(em.ori_tilt_deg), (S, 2))
        self._dip_pos = np.column_stack([r_mag.uniform(-em.mag_area_m, em.mag_area_m, (em.mag_dipoles, 2)),
                                         np.full(em.mag_dipoles, -em.mag_dipole_depth_m)])
        # moment so that the field right above a dipole at z = 0 has magnitude mag_disturbance
        # (a dipole's axial field is 2|m|/r³ in these units)
        mdir = r_mag.normal(size=(em.mag_dipoles, 3))
        mdir /= np.linalg.norm(mdir, axis=1, keepdims=True)
        self._dip_m = mdir * em.mag_disturbance * em.mag_dipole_depth_m ** 3 / 2.0
        self.time_offset = float(r_time.uniform(*em.time_offset_s))

    def _sample_stds(self) -> None:
        """Per-sample standard deviations of the white noises and random walks at ``fps``, and the
        tilt error's and magnetic low-pass's per-sample factors."""
        em = self.em
        self._acc_w, self._acc_rw = discrete_std(em.acc_noise_ug * _UG, em.acc_bias_rw_ug * _UG, self.fps)
        self._gyr_w, self._gyr_rw = discrete_std(em.gyro_noise_dps * _DEG, em.gyro_bias_rw_dps * _DEG, self.fps)
        self._mag_w, _ = discrete_std(em.mag_noise_mgauss * 1e-3 / em.earth_field_gauss, 0.0, self.fps)
        _, self._head_rw = discrete_std(0.0, math.radians(em.ori_heading_drift_deg), self.fps)
        self._tilt_phi = math.exp(-self.dt / em.ori_tilt_tau_s)
        self._maglp_a = 1.0 - math.exp(-self.dt / em.mag_heading_tau_s)

    def _init_soft_tissue(self) -> None:
        """The soft-tissue oscillators (translation, rotation) of each sensor."""
        em = self.em
        hz = np.array([em.soft_tissue_hz.get(s, em.soft_tissue_hz["default"]) for s in self.sensors], float)
        self._st_on = em.soft_tissue_scale > 0
        self._st_T = _oscillator(hz[:, 0], em.soft_tissue_damping, self.dt) + (2 * math.pi * hz[:, 0],)
        self._st_R = _oscillator(hz[:, 1], em.soft_tissue_damping, self.dt) + (2 * math.pi * hz[:, 1],)
        self._xT = self._xR = None  # (S, 2, 3) states [x, v], set on the first frame
        self._prev_gyro_site = None

    def _init_stream(self, S: int) -> None:
        """The streaming state: random walks, packet loss, the delay buffer, the calibration sums."""
        em = self.em
        self._acc_walk = np.zeros((S, 3))
        self._gyr_walk = np.zeros((S, 3))
        self._head_walk = np.zeros(S)
        self._mag_lp = np.zeros(S)
        self._lost = np.zeros(S, bool)
        p = em.packet_loss
        self._p_end = 1.0 / em.packet_loss_burst                       # lost -> received
        self._p_start = p * self._p_end / (1.0 - p) if p > 0 else 0.0  # received -> lost (stationary p)
        self._buf: deque = deque(maxlen=int(math.floor(self.time_offset * self.fps)) + 2)
        self._last: ImuFrame | None = None
        self.lost_frames: list[tuple[int, str]] = []
        self.frame = 0
        self._n_cal = max(1, int(round(em.calib_seconds * self.fps)))
        self._cal_sum = np.zeros((S, 4))
        self._cal_n = 0
        self._q_mount = None  # nominal site-in-bone, from the first frame

    # -- the physical sensor ------------------------------------------------
    def _physical(self, data: mujoco.MjData) -> tuple[np.ndarray, ...]:
        acc, gyro, q_site, pos = self._ro.read(data)
        S = len(self.sensors)
        if self._q_mount is None:
            q_body = data.xquat[self._ro.body]
            self._q_mount = cv.quat_mul(cv.quat_conj(q_body), q_site)
            self._prev_gyro_site = gyro
        q_rel = self._q_mis
        if self._st_on:
            k = self.em.soft_tissue_scale
            alpha = (gyro - self._prev_gyro_site) * self.fps  # angular acceleration, site frame (backward diff)
            self._prev_gyro_site = gyro
            uT, uR = k * acc, k * alpha
            (PT, GT, wT), (PR, GR, wR) = self._st_T, self._st_R
            if self._xT is None:  # start at the static equilibrium of the first frame's drive
                self._xT = np.stack([-uT / wT[:, None] ** 2, np.zeros((S, 3))], 1)
                self._xR = np.stack([-uR / wR[:, None] ** 2, np.zeros((S, 3))], 1)
            xT, xR = self._xT, self._xR
            d_acc = -wT[:, None] ** 2 * xT[:, 0] - 2 * self.em.soft_tissue_damping * wT[:, None] * xT[:, 1] - uT
            q_st = cv.rotvec_to_quat(xR[:, 0])
            w_st = xR[:, 1]
            self._xT = np.einsum("sij,sjk->sik", PT, xT) + GT[:, :, None] * uT[:, None, :]
            self._xR = np.einsum("sij,sjk->sik", PR, xR) + GR[:, :, None] * uR[:, None, :]
            q_rel = cv.quat_mul(q_rel, q_st)
        else:
            d_acc = np.zeros((S, 3))
            q_st = w_st = None
        q_s = cv.quat_mul(q_site, q_rel)                            # true sensor -> world
        acc_s = cv.quat_rotate(cv.quat_conj(q_rel), acc)
        gyro_s = cv.quat_rotate(cv.quat_conj(q_rel), gyro)
        if q_st is not None:
            acc_s = acc_s + cv.quat_rotate(cv.quat_conj(q_st), d_acc)  # tissue's own acceleration
            gyro_s = gyro_s + w_st                                     # and rotation rate (small angle)
        b = self._b_world + self._disturbance(pos)
        mag_s = cv.quat_rotate(cv.quat_conj(q_s), b)
        return cv.quat_mul(self._q_gw, q_s), acc_s, gyro_s, mag_s

    def _disturbance(self, pos: np.ndarray) -> np.ndarray:
        """Field ``(S, 3)`` of the floor dipoles at positions ``pos (S, 3)`` (world frame, Earth-field units)."""
        if self.em.mag_dipoles == 0 or self.em.mag_disturbance == 0:
            return np.zeros_like(pos)
        r = pos[:, None, :] - self._dip_pos[None]                # (S, D, 3)
        d = np.linalg.norm(r, axis=-1, keepdims=True)
        rh = r / d
        m = self._dip_m[None]
        return np.sum((3 * np.sum(m * rh, -1, keepdims=True) * rh - m) / d ** 3, axis=1)

    def _delayed(self, phys: tuple) -> tuple:
        """The physical readings ``time_offset`` s ago, linearly interpolated (slerp for the quaternion)."""
        self._buf.append(phys)
        lag = self.time_offset * self.fps
        k = int(math.floor(lag))
        frac = lag - k
        n = len(self._buf)
        a = self._buf[max(n - 1 - k, 0)]          # newer sample
        b = self._buf[max(n - 2 - k, 0)]          # older sample
        if frac == 0.0 or a is b:
            return a
        q = cv.quat_slerp(a[0], b[0], frac)
        return (q,) + tuple((1 - frac) * x + frac * y for x, y in zip(a[1:], b[1:]))

    # -- public ---------------------------------------------------------------
    def step(self, data: mujoco.MjData) -> ImuFrame:
        """The next sample, from ``data`` after ``mj_inverse`` (qpos, qvel, finite-difference qacc set).

        Returns an :class:`ImuFrame` (arrays ``(S, ·)``, see the class docstring of the module).
        """
        em, S = self.em, len(self.sensors)
        q_g, acc, gyro, mag = self._delayed(self._physical(data))

        # accelerometer and gyro: constant bias + bias random walk + white noise
        # (every draw is made even at zero scale, so each source's stream is independent of the others)
        rn = self._r_noise
        self._acc_walk += rn.normal(0.0, self._acc_rw, (S, 3))
        self._gyr_walk += rn.normal(0.0, self._gyr_rw, (S, 3))
        acc = acc + self._acc_bias + self._acc_walk + rn.normal(0.0, self._acc_w, (S, 3))
        gyro = gyro + self._gyro_bias + self._gyr_walk + rn.normal(0.0, self._gyr_w, (S, 3))
        mag = mag + rn.normal(0.0, self._mag_w, (S, 3))
        # saturation: each axis clipped to the sensor's full scale
        acc = np.clip(acc, -em.acc_range_mps2, em.acc_range_mps2)
        gyro = np.clip(gyro, -math.radians(em.gyro_range_dps), math.radians(em.gyro_range_dps))

        # orientation error of the fusion, in the Xsens global frame
        ro = self._r_ori
        self._tilt = self._tilt_phi * self._tilt + ro.normal(
            0.0, math.radians(em.ori_tilt_deg) * math.sqrt(1 - self._tilt_phi ** 2), (S, 2))
        self._head_walk += ro.normal(0.0, self._head_rw, S)
        if em.mag_heading_gain > 0:
            b_g = cv.quat_rotate(q_g, mag)                         # the field the filter sees, global frame
            mag_err = -np.arctan2(b_g[:, 1], b_g[:, 0])            # north seen at +δ -> heading estimate -δ
            self._mag_lp += self._maglp_a * (em.mag_heading_gain * mag_err - self._mag_lp)
        yaw = self._heading0 + self._head_walk + self._mag_lp
        ez, ex, ey = np.eye(3)[[2, 0, 1]]
        q_err = cv.quat_mul(cv.axis_angle_to_quat(np.broadcast_to(ez, (S, 3)), yaw),
                            cv.quat_mul(cv.axis_angle_to_quat(np.broadcast_to(ex, (S, 3)), self._tilt[:, 0]),
                                        cv.axis_angle_to_quat(np.broadcast_to(ey, (S, 3)), self._tilt[:, 1])))
        quat = cv.quat_mul(q_err, q_g)

        # packet loss: Gilbert-Elliott per sensor; a lost sample repeats the previous output
        u = self._r_loss.random(S)
        self._lost = np.where(self._lost, u >= self._p_end, u < self._p_start) & (self._last is not None)
        out = ImuFrame(quat=quat, acc=acc, gyro=gyro, mag=mag, valid=~self._lost)
        if self._lost.any():
            lost = self._lost
            for name in ("quat", "acc", "gyro", "mag"):
                getattr(out, name)[lost] = getattr(self._last, name)[lost]
            self.lost_frames.extend((self.frame, self.sensors[i]) for i in np.nonzero(lost)[0])
        self._last = ImuFrame(out.quat.copy(), out.acc.copy(), out.gyro.copy(), out.mag.copy(), out.valid)

        if self.frame < self._n_cal:
            self._accumulate_calibration(data, out.quat)
        self.frame += 1
        return out

    def _accumulate_calibration(self, data: mujoco.MjData, q_imu: np.ndarray) -> None:
        R_bw = data.xmat[self._ro.body].reshape(-1, 3, 3)
        if self.em.calib_pose == "tpose":
            root = data.xmat[self._root_body()].reshape(3, 3)
            R_bw = np.broadcast_to(cv.rot_z(float(_yaw(root))), R_bw.shape)
        Z = cv.ZUP_TO_YUP
        R_bv = Z @ R_bw @ Z.T
        R_ref = Z @ cv.quat_to_mat(cv.quat_conj(self._q_gw))
        q_ib = cv.mat_to_quat(np.swapaxes(R_bv, -1, -2) @ R_ref @ cv.quat_to_mat(q_imu))
        if self._cal_n:
            q_ib = np.where(np.sum(q_ib * self._cal_sum, -1, keepdims=True) < 0, -q_ib, q_ib)
        self._cal_sum += q_ib
        self._cal_n += 1

    def _root_body(self) -> int:
        m = self._ro.model
        free = np.nonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_FREE)[0]
        return int(m.jnt_bodyid[free[0]]) if len(free) else 1

    def calibration(self) -> tuple[np.ndarray, np.ndarray]:
        """The calibration to write: ``(q_ref (S, 4), q_ib (S, 4))`` w x y z.

        Meaning (FORMATS.md): ``R_bone_vicon = R_ref @ R_imu @ R_ib.T`` with ``R_imu`` the
        sensor -> Xsens-global orientation and ``R_bone_vicon = ZUP_TO_YUP @ R_bone_world @
        YUP_TO_ZUP`` (the bone's rotation in the Vicon Y-up frame, rest pose = identity).

        How it is estimated (as a real T-pose calibration would be):

        * ``R_ref = ZUP_TO_YUP @ R_gw.T``, the same for every sensor: the studio knows how
          magnetic north lies in its frame (exact, from the sequence heading). Each sensor's
          own heading error is therefore *not* in ``R_ref``; it ends up in ``R_ib``.
        * For every frame ``k`` of the first ``calib_seconds`` (the T-pose hold),
          ``R_ib,k = R_bone_vicon,nominal(k).T @ R_ref @ R_imu,k`` from the recorded (noisy,
          delayed, possibly held) sensor orientation; ``R_ib`` is their normalised
          quaternion mean. With ``calib_pose='tpose'`` the nominal bone rotation is the rest
          pose turned to the root body's true heading (the operator knows where the subject
          faces, not how well the T-pose is held); with ``'vicon'`` it is the true bone rotation.

        So the mounting misalignment is absorbed into ``R_ib`` (as in reality), while the
        fusion's orientation error during the window, the soft-tissue rotation at that time,
        the lag, and any deviation of the held pose from the nominal T-pose remain as
        calibration errors. With the 'none' preset it reproduces the truth
        ``R_ib = ZUP_TO_YUP @ R_mount`` exactly.
        """
        if self._cal_n == 0:
            raise RuntimeError("calibration() needs at least one step() first")
        q_ib = cv.quat_canonical(cv.quat_normalize(self._cal_sum))
        Z = cv.ZUP_TO_YUP
        q_ref = cv.mat_to_quat(Z @ cv.quat_to_mat(cv.quat_conj(self._q_gw)))
        return np.tile(q_ref, (len(self.sensors), 1)), q_ib

    def true_calibration(self) -> tuple[np.ndarray, np.ndarray]:
        """The exact ``(q_ref, q_ib) (S, 4)`` w x y z of the true sensors (nominal mount ∘ misalignment,
        without the zero-mean soft-tissue wobble and the fusion's orientation error)."""
        if self._q_mount is None:
            raise RuntimeError("true_calibration() needs at least one step() first")
        Z = cv.ZUP_TO_YUP
        q_ref = cv.mat_to_quat(Z @ cv.quat_to_mat(cv.quat_conj(self._q_gw)))
        q_ib = cv.mat_to_quat(Z @ cv.quat_to_mat(cv.quat_mul(self._q_mount, self._q_mis)))
        return np.tile(q_ref, (len(self.sensors), 1)), q_ib

    def info(self) -> dict:
        """JSON-ready description for the manifest: error model, draws of this sequence, losses."""
        d = {
            "error_model": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.em).items()},
            "fps": self.fps,
            "sensors": list(self.sensors),
            "global_heading_rad": self.heading,
            "time_offset_s": self.time_offset,
            "mount_misalignment_wxyz": self._q_mis.round(9).tolist(),
            "frames": self.frame,
            "lost_frames": [[int(i), s] for i, s in self.lost_frames],
            "lost_on_disk": "a lost sample repeats the sensor's previous sample",
        }
        if self._q_mount is not None:
            q_ref, q_ib = self.true_calibration()
            d["true_calib_ref_wxyz"] = q_ref.round(9).tolist()
            d["true_calib_bone_wxyz"] = q_ib.round(9).tolist()
        return d


# ---------------------------------------------------------------------------
# A minimal model with IMU sites (tests, the rest check, users without the humanoid)
# ---------------------------------------------------------------------------
@dataclass
class SensorRig:
    """A MuJoCo model with one free body per sensor, each holding site ``imu_<sensor>`` and its
    four sensors: the duck type :class:`ImuSimulator` needs (``model``, ``site_ids``, ``sensor_adr``,
    ``body_ids``). ``body_ids`` maps sensor -> its body id."""

    model: mujoco.MjModel
    site_ids: dict
    sensor_adr: dict
    body_ids: dict


def sensor_rig(names=("Pelvis",), site_quats: dict | None = None, site_pos: dict | None = None,
               magnetic=(0.0, 0.0, 0.0)) -> SensorRig:
    """Build a :class:`SensorRig` with free bodies named after ``names``.

    Args:
        names: sensor names; body ``i`` rests at ``(0, 0.5 i, 1)`` m, frame aligned with the world.
        site_quats: sensor -> site rotation in its body, w x y z (default identity).
        site_pos: sensor -> site position in its body, m (default origin).
        magnetic: ``opt.magnetic`` of the model (world frame) for MuJoCo's magnetometer.
    """
    site_quats = site_quats or {}
    site_pos = site_pos or {}
    spec = mujoco.MjSpec()
    spec.option.magnetic = list(magnetic)
    for i, n in enumerate(names):
        b = spec.worldbody.add_body(name=n, pos=[0.0, 0.5 * i, 1.0])
        b.add_freejoint(name=f"free_{n}")
        b.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.05], mass=1.0)
        b.add_site(name=f"imu_{n}", pos=list(site_pos.get(n, (0.0, 0.0, 0.0))),
                   quat=list(site_quats.get(n, (1.0, 0.0, 0.0, 0.0))))
    st = mujoco.mjtSensor
    kinds = {"acc": st.mjSENS_ACCELEROMETER, "gyro": st.mjSENS_GYRO, "quat": st.mjSENS_FRAMEQUAT,
             "mag": st.mjSENS_MAGNETOMETER}
    for n in names:
        for k, t in kinds.items():
            spec.add_sensor(name=f"{n}_{k}", type=t, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"imu_{n}")
    model = spec.compile()
    site_ids = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"imu_{n}") for n in names}
    adr = {}
    for n in names:
        for k in kinds:
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"{n}_{k}")
            a, d = int(model.sensor_adr[sid]), int(model.sensor_dim[sid])
            adr[(n, k)] = slice(a, a + d)
    body_ids = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in names}
    return SensorRig(model, site_ids, adr, body_ids)


def simulate_rest(error_model: ImuErrorModel | str, rng: np.random.Generator, fps: float, n: int,
                  quat=(1.0, 0.0, 0.0, 0.0), height: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """One sensor lying still for ``n`` samples at ``fps`` Hz: ``(acc (n, 3) m/s², gyro (n, 3) rad/s)``.

    ``quat`` (w x y z) is the sensor's orientation in the world, ``height`` its z in metres.
    The same error model and streaming path as a sequence (for the rest-noise checks).
    """
    rig = sensor_rig(("Pelvis",))
    data = mujoco.MjData(rig.model)
    data.qpos[:3] = [0.0, 0.0, height]
    data.qpos[3:7] = cv.quat_normalize(np.asarray(quat, float))
    data.qvel[:] = 0.0
    data.qacc[:] = 0.0
    mujoco.mj_inverse(rig.model, data)
    sim = ImuSimulator(rig, error_model, rng, fps=fps)
    acc, gyro = np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        f = sim.step(data)
        acc[i], gyro[i] = f.acc[0], f.gyro[0]
    return acc, gyro
