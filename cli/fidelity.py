"""The fidelity workflow: a recording's real IMU stream against the studio's IMUs on the same motion.

It spans the studio (the replay simulates the IMUs from the ground truth,
:mod:`totalcap.sim.studio.replay`) and the estimator's comparison
(:mod:`totalcap.estimator.fidelity`), so it lives in the CLI layer. Where the simulated stream
comes from, per sequence:

* ``sim_root`` given: that dataset's IMU stream of the same subject × sequence (e.g. a synthetic
  dataset, to compare a copy against its original);
* else a ``totalcap replay`` output: the simulated stream it wrote beside the real one;
* else the replay simulated now (kinematic, error model ``none``: clean sensors mounted as the
  recording's calibration says, or at the default places without one).
"""
from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from totalcap.sim.core.errors import UserError

JSON_KEYS = ("ori_median_deg", "ori_p90_deg", "acc_corr_xyz", "acc_rms_ms2", "gyro_corr_xyz", "acc_p99_real",
             "acc_p99_sim")
"""The per-sensor keys of the ``--json`` document."""
SOFT_TISSUE_REF_RMS = 0.055
"""2-25 Hz acceleration residual (m/s², beyond white noise; median over sensors) of the ``xsens``
model's soft tissue at scale 1 against a clean replay of the same motion (docs/real_data.md):
the fitted ``soft_tissue_scale`` is the measured residual over this."""


def simulated_stream(files, root: Path, sim_root: Path | None, physics: bool = False):
    """``(ImuData, source)``: the simulated IMU stream of one sequence (see the module docstring)."""
    from totalcap.sim.formats import layout
    from totalcap.sim.formats.totalcapture import read_sensors, read_sequence_files

    ref = files.ref
    if sim_root is not None:
        other = read_sequence_files(sim_root, ref.subject, ref.seq)
        if other.imu is None:
            raise UserError(f"--sim {sim_root}: {ref.subject}/{ref.seq} has no IMU stream")
        return other.imu, f"{sim_root} (its IMU stream)"
    folder = ref.files["gt_pos"].parent if "gt_pos" in ref.files else None
    if folder is not None and (folder / layout.simulated_sensors_name(ref.seq)).is_file():
        return read_sensors(folder / layout.simulated_sensors_name(ref.seq)), "the replay's simulated stream"
    from totalcap.sim.studio.replay import prepare, simulate_imu

    imu, _ = simulate_imu(prepare(files, None, "none"), physics=physics)
    return imu, "replayed now (kinematic, clean sensors)"


def run_fidelity(root, sim_root=None, subjects=None, sequences=None, physics: bool = False, log=print) -> dict:
    """Compare every sequence of ``root`` with an IMU stream: ``{key: compare() result}``."""
    from totalcap.sim.formats.totalcapture import discover, read_sequence_files

    from totalcap.estimator.fidelity import compare

    root = Path(root)
    refs = [r for r in discover(root) if (subjects is None or r.subject.lower() in subjects)
            and (sequences is None or r.seq in sequences)]
    out = {}
    for ref in refs:
        key = f"{ref.subject}/{ref.seq}"
        files = read_sequence_files(root, ref.subject, ref.seq)
        if files.imu is None:
            log(f"{key}: skipped (no IMU stream)")
            continue
        if sim_root is None and (files.gt_pos is None or files.gt_ori is None):
            log(f"{key}: skipped (no ground truth to simulate from)")
            continue
        sim, source = simulated_stream(files, root, None if sim_root is None else Path(sim_root), physics)
        res = compare(files.imu, sim, files.fps)
        res["source"], res["fps"] = source, files.fps
        out[key] = res
        log(f"{key}: simulated stream from {source}; time offset {res['lag_subframe']:+.2f} frames")
    if not out:
        raise UserError(f"--data {root}: no sequence with an IMU stream to compare")
    return out


def json_document(results: dict) -> dict:
    """The ``--json`` document: ``{"sequences": {key: {"sensors": {name: {JSON_KEYS}}}}}``."""
    return {"sequences": {k: {"sensors": {n: {j: f[j] for j in JSON_KEYS} for n, f in r["sensors"].items()}}
                          for k, r in results.items()}}


def table(results: dict) -> str:
    """The printed table, one row per sequence × sensor."""
    def c3(v):
        return "  n/a  n/a  n/a" if v is None else " ".join(f"{x:5.2f}" for x in v)

    lines = [f"{'sequence':14} {'sensor':9} {'ori med/p90 deg':>15} | {'acc corr x y z':17} {'rms':>5} | "
             f"{'gyro corr x y z':17} {'rms':>5} | |a| p99 real/sim"]
    lines.append("-" * len(lines[0]))
    for k, r in results.items():
        for n, f in r["sensors"].items():
            g = "  n/a" if f["gyro_rms_rads"] is None else f"{f['gyro_rms_rads']:5.2f}"
            lines.append(f"{k:14} {n:9} {f['ori_median_deg']:7.1f}/{f['ori_p90_deg']:<7.1f} | {c3(f['acc_corr_xyz'])} "
                         f"{f['acc_rms_ms2']:5.2f} | {c3(f['gyro_corr_xyz'])} {g} | "
                         f"{f['acc_p99_real']:5.1f} / {f['acc_p99_sim']:5.1f}")
    lines.append("acc rms m/s², gyro rms rad/s (world frame); orientation after fitting one constant rotation on "
                 "each side per sensor")
    return "\n".join(lines)


def figure(results: dict, path) -> None:
    """The PNG: per sensor the |a| spectra of both streams (the first sequence) and the |a| percentiles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from totalcap.sim.core.errors import atomic_path

    key, r = next(iter(results.items()))
    names = list(r["sensors"])
    cols = 5
    rows = math.ceil((len(names) + 1) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
    for ax, n in zip(axes.ravel(), names):
        (fr, pr), (fs, ps) = r["sensors"][n]["_spec"]
        ax.semilogy(fr, pr, label="real", lw=1)
        ax.semilogy(fs, ps, label="sim", lw=1)
        f = r["sensors"][n]
        ax.set_title(f"{n}: {f['ori_median_deg']:.1f}°, acc r {np.mean(f['acc_corr_xyz']):.2f}", fontsize=8)
        ax.tick_params(labelsize=6)
    ax = axes.ravel()[len(names)]
    x = np.arange(len(names))
    ax.bar(x - 0.2, [r["sensors"][n]["acc_p99_real"] for n in names], 0.4, label="real")
    ax.bar(x + 0.2, [r["sensors"][n]["acc_p99_sim"] for n in names], 0.4, label="sim")
    ax.set_xticks(x, names, rotation=90, fontsize=5)
    ax.set_title("|a| p99, m/s²", fontsize=8)
    ax.legend(fontsize=6)
    for a in axes.ravel()[len(names) + 1:]:
        a.axis("off")
    axes[0, 0].legend(fontsize=6)
    fig.suptitle(f"{key}: |a| spectra (Hz), real vs simulated", fontsize=10)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def fitted_preset(results: dict) -> dict:
    """The ``--fit`` preset (``generate --imu-noise FILE`` reads it): the ``xsens`` model with the
    fitted fields (median over the sequences), and what was measured."""
    from totalcap.sim.studio.imu import ImuErrorModel, imu_preset_json

    from totalcap.estimator.fidelity import fit_error_model

    fits = {k: fit_error_model(r, r["fps"]) for k, r in results.items()}
    f = {k: float(np.nanmedian([fl[k] if k != "time_offset_s" else fl[k][0] for fl, _ in fits.values()]))
         for k in next(iter(fits.values()))[0]}
    base = ImuErrorModel()
    f = {k: v for k, v in f.items() if math.isfinite(v)}          # a figure nothing measured keeps the default
    ratio = float(np.clip(f.get("soft_tissue_peak_hz", 9.0) / 9.0, 0.3, 3.0))
    em = replace(base, acc_noise_ug=f.get("acc_noise_ug", base.acc_noise_ug),
                 acc_bias_mps2=f.get("acc_bias_mps2", base.acc_bias_mps2),
                 gyro_noise_dps=f.get("gyro_noise_dps", base.gyro_noise_dps),
                 gyro_bias_dps=f.get("gyro_bias_dps", base.gyro_bias_dps),
                 ori_tilt_deg=f.get("ori_tilt_deg", base.ori_tilt_deg),
                 ori_heading_deg=f.get("ori_heading_deg", base.ori_heading_deg),
                 soft_tissue_scale=float(np.clip(f.get("soft_tissue_rms_ms2", SOFT_TISSUE_REF_RMS)
                                                 / SOFT_TISSUE_REF_RMS, 0.0, 5.0)),
                 soft_tissue_hz={s: (a * ratio, b * ratio) for s, (a, b) in base.soft_tissue_hz.items()},
                 time_offset_s=(f.get("time_offset_s", 0.0),) * 2)
    measured = {k: {"fields": fl, "per_sensor": per} for k, (fl, per) in fits.items()}
    return imu_preset_json(em, fit={"from": "totalcap fidelity --fit", "measured": _jsonable(measured),
                                    "note": "beyond the simulated stream; soft tissue: scale = residual / "
                                            f"{SOFT_TISSUE_REF_RMS} m/s², frequencies x {ratio:.2f}"})


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return None if not math.isfinite(float(x)) else float(x)
    return x


def write_json(path, doc: dict) -> None:
    from totalcap.sim.core.errors import atomic_write_text

    atomic_write_text(path, json.dumps(_jsonable(doc), indent=1) + "\n")


__all__ = ["run_fidelity", "json_document", "table", "figure", "fitted_preset", "write_json"]
