"""Regenerate ``humanoid_models/totalcap_humanoid.xml`` (the default humanoid).

    python -m totalcap.sim.studio.build_humanoid

Writes :func:`totalcap.sim.studio.humanoid.default_model_xml` (default BodyShape, 13 IMU sites, the
default 8-camera rig when :mod:`totalcap.sim.studio.rig` is present) atomically. A test checks that
the shipped file equals a fresh build, so run this after changing the builder or
the rig.
"""
from __future__ import annotations


def main() -> int:
    from totalcap.sim.core.errors import atomic_write_text
    from totalcap.sim.studio.humanoid import DEFAULT_MODEL_PATH, default_model_xml

    atomic_write_text(DEFAULT_MODEL_PATH, default_model_xml())
    print(f"wrote {DEFAULT_MODEL_PATH}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
