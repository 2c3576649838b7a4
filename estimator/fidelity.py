"""Fidelity of simulated IMUs: a real IMU stream against a simulated one of the same motion, per sensor.

:func:`compare` takes two streams of the same sensors (``(T, S, ·)``, quaternions **w x y z**
sensor -> Xsens global, acceleration m/s² in the sensor frame with gravity, gyro rad/s) and
measures, per sensor:

* the **alignment** the comparison needs: the time offset (frames; the cross-correlation peak
  of the angular speeds, which no constant rotation changes; positive = the real stream is
  late) and two constant rotations, ``R_real(t) ≈ A · R_sim(t) · B`` (``A``: the simulated
  Xsens global frame into the real one, a heading and a small tilt; ``B``: the real sensor frame
  into the simulated one, the mounting), fitted by alternating quaternion means (chordal L2);
* **orientation agreement**: the angle of ``Aᵀ R_real Bᵀ R_simᵀ``, median and 90th percentile, °;
* **world-frame acceleration**: ``Aᵀ R_real a_real − g`` against ``R_sim a_sim − g`` (free
  acceleration in the simulated global frame, Z up): correlation per axis and the RMS of the
  vector difference, m/s²;
* the same for the **gyroscope** (``Aᵀ R_real ω_real`` against ``R_sim ω_sim``), rad/s;
* ``|a|`` percentiles (50, 90, 99) of each stream and the Welch spectra of ``|a|``.

:func:`fit_error_model` turns the residuals into error-model parameters (the fields of
``totalcap.sim.studio.imu.ImuErrorModel``): white noise (robust second differences of the
residual), constant bias (mean residual), soft-tissue amplitude and band (the residual's
2-25 Hz content and its spectral peak), orientation noise (tilt and heading of the residual
rotation) and the time offset. They measure what the real stream has *beyond* the simulated
one: against a clean simulation (preset ``none``), the real stream's own errors.
"""
from __future__ import annotations

import math

import numpy as np

from totalcap.sim.core import conventions as cv

GRAVITY = np.array([0.0, 0.0, 9.81])
"""Gravity's specific force in a Z-up frame, m/s²."""
MAX_LAG = 30
"""Largest time offset searched, frames (0.5 s at 60 Hz)."""
_UG = 9.81e-6
SOFT_TISSUE_BAND_HZ = (2.0, 25.0)
"""Band of the soft-tissue residual (wobbling-mass frequencies of 3-15 Hz and their spread)."""


def _qmean(q: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of unit quaternions ``(N, 4)`` (sign-blind): the top eigenvector of ``Σ q qᵀ``."""
    w, v = np.linalg.eigh(q.T @ q)
    return cv.quat_canonical(v[:, -1])


def fit_rotations(q_real: np.ndarray, q_sim: np.ndarray, iters: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Constant ``(qa, qb)`` w x y z with ``q_real ≈ qa ⊗ q_sim ⊗ qb`` over ``(N, 4)`` samples."""
    qb = np.array([1.0, 0.0, 0.0, 0.0])
    qa = qb
    for _ in range(iters):
        qa = _qmean(cv.quat_mul(q_real, cv.quat_conj(cv.quat_mul(q_sim, qb))))
        qb = _qmean(cv.quat_mul(cv.quat_conj(cv.quat_mul(qa, q_sim)), q_real))
    return qa, qb


def angular_speed(q: np.ndarray, fps: float) -> np.ndarray:
    """``|ω| (T,)`` rad/s of unit quaternions ``(T, 4)`` from consecutive samples (first = second)."""
    d = np.abs(np.sum(q[1:] * q[:-1], axis=-1))
    w = 2.0 * np.arccos(np.clip(d, 0.0, 1.0)) * fps
    return np.concatenate([w[:1], w]) if len(w) else np.zeros(len(q))


def estimate_offset(q_real: np.ndarray, q_sim: np.ndarray, fps: float, max_lag: int = MAX_LAG) -> tuple[int, float]:
    """``(frames, subframe)``: real sample ``t + frames`` is simulated sample ``t``, from the
    angular speeds of ``(T, S, 4)`` streams (all sensors pooled; ``subframe`` refined by a parabola)."""
    a = np.stack([angular_speed(q_real[:, s], fps) for s in range(q_real.shape[1])], 1)
    b = np.stack([angular_speed(q_sim[:, s], fps) for s in range(q_sim.shape[1])], 1)
    lags = range(-max_lag, max_lag + 1)
    c = []
    for L in lags:
        x, y = (a[L:], b[:len(b) - L]) if L >= 0 else (a[:L], b[-L:])
        n = min(len(x), len(y))
        x, y = x[:n].ravel(), y[:n].ravel()
        ok = np.isfinite(x) & np.isfinite(y)
        c.append(np.corrcoef(x[ok], y[ok])[0, 1] if ok.sum() > 10 and x[ok].std() > 0 and y[ok].std() > 0 else -1.0)
    c = np.nan_to_num(np.array(c), nan=-1.0)
    k = int(np.argmax(c))
    sub = float(k)
    if 0 < k < len(c) - 1:
        den = c[k - 1] - 2 * c[k] + c[k + 1]
        sub = k + (0.5 * (c[k - 1] - c[k + 1]) / den if den < 0 else 0.0)
    return k - max_lag, sub - max_lag


def _overlap(real, sim, lag: int):
    """The two streams' arrays cut to their common samples under ``lag`` (real ``t + lag`` = sim ``t``)."""
    T = min(len(real[0]), len(sim[0]))
    if lag >= 0:
        r = slice(lag, T)
        s = slice(0, T - lag)
    else:
        r = slice(0, T + lag)
        s = slice(-lag, T)
    return [None if x is None else x[r] for x in real], [None if x is None else x[s] for x in sim]


def _corr(x: np.ndarray, y: np.ndarray) -> list[float]:
    out = []
    for k in range(x.shape[-1]):
        a, b = x[:, k], y[:, k]
        out.append(float(np.corrcoef(a, b)[0, 1]) if a.std() > 1e-12 and b.std() > 1e-12 else
                   (1.0 if np.allclose(a, b) else 0.0))
    return out


def _spectrum(x: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    from scipy.signal import welch

    x = x - x.mean()
    f, p = welch(x, fs=fps, nperseg=min(256, len(x)))
    return f, p


def compare_sensor(real: tuple, sim: tuple, fps: float) -> dict:
    """One sensor: ``real``, ``sim`` = ``(quat (N, 4), acc (N, 3), gyro (N, 3) or None)`` already
    aligned in time and finite -> its figures (see the module docstring) plus the arrays the fit
    and the figure use (keys starting with ``_``)."""
    qr, ar, gr = real
    qs, as_, gs = sim
    qa, qb = fit_rotations(qr, qs)
    E = cv.quat_mul(cv.quat_mul(cv.quat_conj(qa), qr), cv.quat_conj(cv.quat_mul(qs, qb)))
    ang = np.degrees(cv.quat_angle(E))
    Rr = cv.quat_to_mat(cv.quat_mul(cv.quat_conj(qa), qr))       # real sensor -> simulated global
    Rs = cv.quat_to_mat(qs)
    fa_r = np.einsum("tij,tj->ti", Rr, ar) - GRAVITY
    fa_s = np.einsum("tij,tj->ti", Rs, as_) - GRAVITY
    na_r, na_s = np.linalg.norm(ar, axis=-1), np.linalg.norm(as_, axis=-1)
    out = {
        "ori_median_deg": float(np.median(ang)), "ori_p90_deg": float(np.percentile(ang, 90)),
        "acc_corr_xyz": _corr(fa_r, fa_s), "acc_rms_ms2": float(np.sqrt(np.mean(np.sum((fa_r - fa_s) ** 2, -1)))),
        "gyro_corr_xyz": None, "gyro_rms_rads": None,
        "acc_p50_real": float(np.percentile(na_r, 50)), "acc_p50_sim": float(np.percentile(na_s, 50)),
        "acc_p90_real": float(np.percentile(na_r, 90)), "acc_p90_sim": float(np.percentile(na_s, 90)),
        "acc_p99_real": float(np.percentile(na_r, 99)), "acc_p99_sim": float(np.percentile(na_s, 99)),
        "_E": E, "_qb": qb, "_acc_res": ar - cv.quat_rotate(cv.quat_conj(qb), as_),
        "_spec": (_spectrum(na_r, fps), _spectrum(na_s, fps)),
    }
    if gr is not None and gs is not None:
        w_r, w_s = np.einsum("tij,tj->ti", Rr, gr), np.einsum("tij,tj->ti", Rs, gs)
        out["gyro_corr_xyz"] = _corr(w_r, w_s)
        out["gyro_rms_rads"] = float(np.sqrt(np.mean(np.sum((w_r - w_s) ** 2, -1))))
        out["_gyro_res"] = gr - cv.quat_rotate(cv.quat_conj(qb), gs)
    return out


def compare(real, sim, fps: float = 60.0, lag: int | None = None) -> dict:
    """Compare two streams (:class:`totalcap.sim.formats.totalcapture.ImuData` or anything with
    ``names, quat, acc, gyro, valid``) sensor by sensor (the sensors both have).

    ``lag``: real sample ``t + lag`` is simulated sample ``t`` (None: :func:`estimate_offset`).
    Returns ``{"lag_frames", "lag_subframe", "frames", "sensors": {name: figures}}``; a sensor's
    figures hold the public keys of :func:`compare_sensor` and private ``_``-keys (drop them with
    :func:`public`).
    """
    names = [n for n in real.names if n in sim.names]
    ir, is_ = [real.names.index(n) for n in names], [sim.names.index(n) for n in names]
    qr = cv.quat_normalize(np.nan_to_num(real.quat[:, ir]) + np.array([1e-12, 0, 0, 0]))
    qs = cv.quat_normalize(np.nan_to_num(sim.quat[:, is_]) + np.array([1e-12, 0, 0, 0]))
    sub = None
    if lag is None:
        lag, sub = estimate_offset(qr, qs, fps)
    R, S = _overlap([qr, real.acc[:, ir], None if real.gyro is None else real.gyro[:, ir], real.valid[:, ir]],
                    [qs, sim.acc[:, is_], None if sim.gyro is None else sim.gyro[:, is_], sim.valid[:, is_]], lag)
    out = {"lag_frames": int(lag), "lag_subframe": float(lag if sub is None else sub), "frames": int(len(R[0])),
           "sensors": {}}
    for k, n in enumerate(names):
        ok = R[3][:, k] & S[3][:, k] & np.isfinite(R[1][:, k]).all(-1) & np.isfinite(S[1][:, k]).all(-1)
        if R[2] is not None and S[2] is not None:
            ok &= np.isfinite(R[2][:, k]).all(-1) & np.isfinite(S[2][:, k]).all(-1)
        if ok.sum() < 10:
            continue
        g = (lambda X: None if X[2] is None else X[2][ok, k])
        out["sensors"][n] = compare_sensor((R[0][ok, k], R[1][ok, k], g(R)), (S[0][ok, k], S[1][ok, k], g(S)), fps)
    return out


def public(result: dict) -> dict:
    """``result`` of :func:`compare` without the private arrays (JSON-ready)."""
    return {**{k: v for k, v in result.items() if k != "sensors"},
            "sensors": {n: {k: v for k, v in f.items() if not k.startswith("_")} for n, f in result["sensors"].items()}}


def _white_std(res: np.ndarray) -> float:
    """Per-sample std of white noise in ``res (N, 3)``: robust std of its second differences / √6."""
    d2 = res[2:] - 2 * res[1:-1] + res[:-2]
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2, 0))) / math.sqrt(6.0)) if len(d2) else 0.0


def _band(res: np.ndarray, fps: float) -> tuple[float, float]:
    """``(rms, peak Hz)`` of ``res (N, 3)`` in :data:`SOFT_TISSUE_BAND_HZ` (Welch, axes summed)."""
    from scipy.signal import welch

    lo, hi = SOFT_TISSUE_BAND_HZ
    f, p = welch(res - res.mean(0), fs=fps, nperseg=min(256, len(res)), axis=0)
    p = p.sum(-1)
    m = (f >= lo) & (f <= min(hi, fps / 2))
    if not m.any():
        return 0.0, float("nan")
    df = f[1] - f[0]
    return float(math.sqrt(max(p[m].sum() * df, 0.0))), float(f[m][np.argmax(p[m])])


def fit_error_model(result: dict, fps: float = 60.0) -> tuple[dict, dict]:
    """``(fields, measured)`` from a :func:`compare` result: ``fields`` are ImuErrorModel field
    values (``acc_noise_ug``, ``gyro_noise_dps``, ``acc_bias_mps2``, ``gyro_bias_dps``,
    ``ori_tilt_deg``, ``ori_heading_deg``, ``time_offset_s``) and the soft-tissue figures
    (``soft_tissue_rms_ms2``, ``soft_tissue_peak_hz``: the 2-25 Hz residual beyond the white
    noise, median over sensors, for the caller to map onto the model); ``measured`` has the same
    figures per sensor."""
    per = {}
    for n, f in result["sensors"].items():
        r = f["_acc_res"]
        E = f["_E"]
        z = cv.quat_rotate(E, np.array([0.0, 0.0, 1.0]))
        tilt = np.degrees(np.arccos(np.clip(z[:, 2], -1, 1)))
        Rm = cv.quat_to_mat(E)
        yaw = np.degrees(np.arctan2(Rm[:, 1, 0], Rm[:, 0, 0]))
        sw = _white_std(r)
        rms, peak = _band(r, fps)
        lo, hi = SOFT_TISSUE_BAND_HZ
        white_band = sw * math.sqrt(3 * 2 * (min(hi, fps / 2) - lo) / fps)   # white noise's own share
        d = {"acc_white_mps2": sw, "acc_noise_ug": sw / math.sqrt(fps / 2) / _UG,
             "acc_bias_mps2": float(np.sqrt(np.mean(r.mean(0) ** 2))),
             "ori_tilt_deg": float(np.sqrt(np.mean(tilt ** 2))), "ori_heading_deg": float(np.sqrt(np.mean(yaw ** 2))),
             "soft_tissue_rms_ms2": float(math.sqrt(max(rms ** 2 - white_band ** 2, 0.0))), "soft_tissue_peak_hz": peak}
        if "_gyro_res" in f:
            g = f["_gyro_res"]
            gw = _white_std(g)
            d.update(gyro_white_rads=gw, gyro_noise_dps=math.degrees(gw) / math.sqrt(fps / 2),
                     gyro_bias_dps=math.degrees(float(np.sqrt(np.mean(g.mean(0) ** 2)))))
        per[n] = d
    if not per:
        raise ValueError("no sensor to fit")
    keys = sorted({k for d in per.values() for k in d})
    med = {k: float(np.nanmedian([d[k] for d in per.values() if k in d])) for k in keys}
    lag_s = max(result["lag_subframe"], 0.0) / fps
    fields = {k: med[k] for k in ("acc_noise_ug", "gyro_noise_dps", "acc_bias_mps2", "gyro_bias_dps",
                                   "ori_tilt_deg", "ori_heading_deg", "soft_tissue_rms_ms2", "soft_tissue_peak_hz")
              if k in med}
    fields["time_offset_s"] = (lag_s, lag_s)
    return fields, per


compare_imu = compare
"""The package-level name of :func:`compare` (``totalcap.estimator.compare_imu``)."""

__all__ = ["compare", "compare_imu", "compare_sensor", "public", "fit_error_model", "fit_rotations", "estimate_offset"]
