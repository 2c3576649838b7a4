"""totalcap.sim.formats: every reader and writer, converting to the internal conventions here only.

One module per format, over one reading layer and one layout:

* :mod:`~totalcap.sim.formats.text` — bytes -> UTF-8 text -> finite, range-checked numbers
  (every problem a :class:`~totalcap.sim.core.errors.FormatError` naming file, line, field);
* :mod:`~totalcap.sim.formats.layout` — every file name of the TotalCapture dataset layout;
* :mod:`~totalcap.sim.formats.bvh` — BVH motion files;
* :mod:`~totalcap.sim.formats.asf_amc` — Acclaim ASF/AMC (CMU, HDM05), read as a BVH;
* :mod:`~totalcap.sim.formats.totalcapture` — ground truth, ``.sensors``, IMU calibrations,
  ``manifest.json``, discovery and loading of a sequence;
* :mod:`~totalcap.sim.formats.calibration` — ``calibration.cal``;
* :mod:`~totalcap.sim.formats.mattes` — matte videos;
* :mod:`~totalcap.sim.formats.xsens` — Xsens MT Manager exports;
* :mod:`~totalcap.sim.formats.alignment` — streams of unequal length on one frame index.

Example::

    from totalcap.sim.formats import discover, load_sequence, read_bvh

    ref = discover("data")[0]
    seq = load_sequence("data", ref.subject, ref.seq)   # gt_pos (T, 21, 3) m, Z up
    motion = read_bvh("walk.bvh")                       # metres, Z up, quaternions w x y z
"""
from totalcap.sim.formats.asf_amc import parse_asf_amc, read_asf_amc, read_motion_file
from totalcap.sim.formats.bvh import parse_bvh, read_bvh, write_bvh
from totalcap.sim.formats.calibration import read_calibration, write_calibration
from totalcap.sim.formats.mattes import MatteReader, MatteWriter, read_matte_video, write_matte_video
from totalcap.sim.formats.totalcapture import (
    Sequence,
    SequenceRef,
    discover,
    iter_mattes,
    load_sequence,
    read_gt_ori,
    read_gt_pos,
    read_imu_calibration,
    read_manifest,
    read_sensors,
    write_ground_truth,
    write_imu_calibration,
    write_sensors,
)
from totalcap.sim.formats.xsens import read_xsens_export

__all__ = [
    "parse_bvh", "read_bvh", "write_bvh", "parse_asf_amc", "read_asf_amc", "read_motion_file",
    "read_calibration", "write_calibration",
    "MatteReader", "MatteWriter", "read_matte_video", "write_matte_video",
    "Sequence", "SequenceRef", "discover", "iter_mattes", "load_sequence", "read_gt_ori", "read_gt_pos",
    "read_imu_calibration", "read_manifest", "read_sensors", "write_ground_truth", "write_imu_calibration",
    "write_sensors",
    "read_xsens_export",
]
