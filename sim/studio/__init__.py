"""totalcap.sim.studio: the simulated capture studio (a MuJoCo humanoid, its motions, the sensors
and cameras, and the dataset generator).

The public names, imported on first use (``import totalcap.sim.studio`` stays cheap; MuJoCo and
the renderer load only when a name that needs them is asked for)::

    from totalcap.sim.studio import GenerateConfig, compile_humanoid, generate_dataset, load_motion

    cfg = GenerateConfig(motions=("procedural",), sequences=("walking1",), subjects=1,
                         max_frames=60, out="data")
    generate_dataset(cfg)                   # a TotalCapture-layout dataset (generate.generate)
    h = compile_humanoid()
    motion, _ = load_motion("procedural:walking1", h.skeleton, seconds=4.0)

Modules: :mod:`.humanoid` (body shapes, the MJCF humanoid), :mod:`.motions` (the procedural
library; :mod:`.augment`: more motion from a few clips), :mod:`.sources` (one loader for procedural and BVH motions), :mod:`.retarget`
(its joint maps: :mod:`.joint_maps`; the source cleaned first: :mod:`.source_cleaning`),
:mod:`.playback` (kinematic; its feet on the floor: :mod:`.ground_contact`), :mod:`.physics`, :mod:`.imu`, :mod:`.render`, :mod:`.rig`,
:mod:`.body_mesh` (a skinned Anny body fitted to a skeleton; not yet used by the generator),
:mod:`.generate` and :mod:`.engines` (where shards run), :mod:`.replay` (a recording's ground truth played
in the studio).
"""
from __future__ import annotations

from totalcap.sim.core.lazy import lazy_exports

_EXPORTS = {
    "GenerateConfig": "generate", "Shard": "generate", "generate_dataset": "generate",
    "plan_shards": "generate", "run_shard": "generate",
    "LocalEngine": "engines", "RayEngine": "engines", "make_engine": "engines",
    "load_motion": "sources",
    "BodyShape": "humanoid", "SUBJECT_SHAPES": "humanoid", "Humanoid": "humanoid",
    "compile_humanoid": "humanoid", "random_shape": "humanoid",
    "BodyMesh": "body_mesh", "fit_phenotype": "body_mesh", "load_body_data": "body_mesh",
    "humanoid_overrides": "body_physics",
    "GarmentSpec": "garments", "GarmentLayer": "garments", "sample_garment": "garments",
    "library": "motions", "extra_library": "motions", "augment_clip": "augment",
    "prepare_motion": "retarget", "retarget_motion": "retarget",
    "JOINT_MAPS": "joint_maps", "match_scheme": "joint_maps",
    "iter_playback": "playback",
    "clean_source": "source_cleaning", "plant_motion": "ground_contact",
    "PhysicsConfig": "physics", "PhysicsPlayback": "physics", "PhysicsTrackingError": "physics",
    "ImuSimulator": "imu",
    "SilhouetteRenderer": "render",
    "default_rig": "rig", "load_rig": "rig", "random_rig": "rig", "RigRanges": "rig",
    "ReplayConfig": "replay", "replay_dataset": "replay",
}
"""Public name -> the module of this package that defines it."""

_ALIASES = {"generate_dataset": "generate", "retarget_motion": "retarget"}
"""Public names that differ from the function's own: ``generate`` and ``retarget`` are also the
names of this package's modules, which the import system binds on the package once imported."""

__getattr__, __dir__, __all__ = lazy_exports(__name__, _EXPORTS, aliases=_ALIASES)
