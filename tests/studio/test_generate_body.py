"""``generate --body mesh|capsules`` against oracles: MuJoCo's kinematics (the skinned mesh's
joints and rigid parts vs ``d.xpos`` / ``d.xmat``), a ray cast and the rasterizer of the posed
mesh (the written mattes), the subject's mass (the recorded volume), the digest of a dataset made
before the option (capsules), and itself (the same command and seed -> the same bytes)."""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import totalcap.sim  # noqa: F401  (MUJOCO_GL before mujoco is imported)
import mujoco
import numpy as np
import pytest

from totalcap.sim.core.errors import UserError
from totalcap.sim.core.topology import TC_JOINTS
from totalcap.sim.formats.mattes import read_matte_video
from totalcap.sim.studio import body_mesh as bm
from totalcap.sim.studio import subject_body as sb
from totalcap.sim.studio.generate import (GenerateConfig, _load_motion, _rig, generate, plan_shards,
                                          subject_shape)
from totalcap.sim.studio.humanoid import compile_humanoid
from totalcap.sim.studio.mesh_render import rasterize_silhouette
from totalcap.sim.studio.playback import iter_playback
from tests.studio.test_mesh_render import ray_cast

if not bm.DEFAULT_BODY_DATA.is_file():
    pytest.skip(f"{bm.DEFAULT_BODY_DATA} is absent (build it with scripts/derive_body_model.py)",
                allow_module_level=True)

RES = (96, 54)
BASE = GenerateConfig(motions=("procedural",), sequences=("acting1",), subjects=1, resolution=RES,
                      max_frames=4, seconds=1.0, seed=3, imu_noise="none", matte_noise="none")


@pytest.fixture(scope="module")
def mesh_dataset(tmp_path_factory):
    cfg = replace(BASE, out=str(tmp_path_factory.mktemp("mesh") / "out"))
    generate(cfg, progress=False)
    return cfg


def _frames(cfg, subject_index=1, seq="acting1"):
    """The shard's humanoid, rig and playback (the generator's own motion preparation)."""
    shard = next(s for s in plan_shards(cfg)[0] if s.subject_index == subject_index and s.seq == seq)
    shape = subject_shape(cfg, subject_index)
    motion, _ = _load_motion(cfg, shard, shape.skeleton())
    rig = _rig(cfg, shard)
    hum = compile_humanoid(shape, cameras=rig)
    return hum, rig, iter_playback(hum, motion, mujoco.MjData(hum.model))


def test_the_option_and_its_validation(tmp_path, capsys):
    from totalcap.cli import main

    assert GenerateConfig().body == "mesh" and GenerateConfig().to_json()["body"] == "mesh"
    caps = GenerateConfig(body="capsules")
    assert "body" not in caps.to_json()
    # the digest of the default configuration before the option existed (git 1a07891): a capsule
    # dataset made then resumes with body='capsules'
    assert caps.digest() == "66600c51338ba3cc6e5decefabef8c1764dbc8f4d44693f575cfeac37af2ca0d"
    assert GenerateConfig().digest() != caps.digest()
    with pytest.raises(UserError, match="--body: expected one of mesh, capsules, got 'cloth'"):
        plan_shards(replace(BASE, body="cloth"))
    assert main(["generate", "--motions", "procedural", "--out", str(tmp_path / "x"), "--body", "cloth"]) == 2
    assert "--body: invalid choice: 'cloth'" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_manifest_records_the_body(mesh_dataset):
    man = json.loads((Path(mesh_dataset.out) / "manifest.json").read_text())
    assert man["config"]["body"] == "mesh"
    rec = man["subjects"]["S1"]["body"]
    shape = subject_shape(mesh_dataset, 1)
    assert set(rec) == {"model", "phenotype", "garment", "height_m", "mass_kg", "volume_l", "fit"}
    assert rec["model"].startswith("anny-derived:body_anny.npz@") and len(rec["model"].split("@")[1]) == 16
    assert rec["fit"]["prior"] is None                                   # S1: a named shape, no drawn prior
    from totalcap.sim.studio.garments import GarmentSpec

    assert rec["garment"] == sb.subject_garment(mesh_dataset, 1).to_json()   # drawn from the subject's seed
    assert GarmentSpec.from_json(rec["garment"]) == sb.subject_garment(mesh_dataset, 1)
    assert set(rec["phenotype"]) == {"gender", "age", "muscle", "weight", "height", "proportions"}
    assert rec["phenotype"]["gender"] == 1.0 and shape.sex == "female"
    assert rec["mass_kg"] == shape.mass and 0.95 <= rec["volume_l"] / rec["mass_kg"] <= 1.05
    assert abs(rec["height_m"] - shape.height) < 0.02   # head top on Head_End (0 mm), soles on the floor


def test_capsule_manifest_has_no_body(tmp_path):
    cfg = replace(BASE, out=str(tmp_path / "caps"), body="capsules", max_frames=2)
    generate(cfg, progress=False)
    man = json.loads((tmp_path / "caps" / "manifest.json").read_text())
    assert "body" not in man["config"] and "body" not in man["subjects"]["S1"]


def test_rest_frames_are_identity_and_skinned_joints_are_mujocos(mesh_dataset):
    # 3 s of acting1: a still pose (arms lowered, 73 deg) for 1.2 s, then arms turning up to 110 deg
    hum, rig, frames = _frames(replace(mesh_dataset, max_frames=None, seconds=3.0))
    d0 = mujoco.MjData(hum.model)
    mujoco.mj_kinematics(hum.model, d0)       # qpos0: every joint at rest
    assert np.allclose(d0.xquat[1:], [1.0, 0, 0, 0], atol=1e-12)
    body = sb.subject_body(mesh_dataset, 1)
    ms = sb.MeshSilhouettes(hum, rig, body)
    ids = [hum.body_ids[n] for n in TC_JOINTS]
    W = body.skin_weights
    worst = 0.0
    for i, d in frames:
        if i % 12:
            continue
        gq, root = ms.global_pose(d)
        joints = body.joint_positions(gq[None], root[None])[0]
        worst = max(worst, np.abs(joints - d.xpos[ids]).max())
        # a vertex skinned to one joint alone moves rigidly with that joint's MuJoCo body
        v = body.pose(gq[None], root[None])[0]
        for j in ("Head", "LeftUpLeg", "RightForeArm"):
            k = TC_JOINTS.index(j)
            rigid = W[:, k] > 1 - 1e-9
            b = hum.body_ids[j]
            want = d.xpos[b] + (body.rest_vertices[rigid] - body.rest_joints[k]) @ d.xmat[b].reshape(3, 3).T
            assert rigid.sum() > 20 and np.allclose(v[rigid], want, atol=1e-9), j
    assert worst < 1e-9, worst      # measured: float rounding (6e-16 m)


def test_mattes_are_the_rasterized_and_ray_cast_mesh(mesh_dataset):
    """The written mattes are the subject's clothed mesh (its garment layer's closed surface,
    which contains the naked body) rasterized on every camera, frame by frame."""
    from totalcap.sim.studio.garments import GarmentLayer

    hum, rig, frames = _frames(mesh_dataset)
    body = sb.subject_body(mesh_dataset, 1)
    layer = GarmentLayer(body, sb.subject_garment(mesh_dataset, 1), mesh_dataset.fps)
    ms = sb.MeshSilhouettes(hum, rig, body)
    out = Path(mesh_dataset.out) / "S1" / "acting1"
    written = np.stack([read_matte_video(out / f"TC_S1_acting1_cam{k + 1}_matte.mkv") for k in range(len(rig))], 1)
    for i, d in frames:
        gq, root = ms.global_pose(d)
        naked = body.pose(gq[None], root[None])[0]
        (v, faces, _), = layer.step(gq, root, naked)
        want = np.stack([rasterize_silhouette(c, v, faces) for c in rig])
        assert not (np.stack([rasterize_silhouette(c, naked, body.faces) for c in rig]) & ~want).any()
        assert np.array_equal(written[i] >= 128, want), i          # matte noise 'none': the clean masks
        assert np.array_equal(np.unique(written[i]), [0, 255])
        assert want.sum(axis=(1, 2)).min() > 20      # every camera sees the subject (measured: 40-70 px at 96x54)
        if i == 1:   # a ray cast of the same mesh on one camera (the lens term included)
            rc = ray_cast(rig[0], v, faces)
            assert (rc != want[0]).sum() <= 2, (rc != want[0]).sum()   # measured: 0 pixels


def test_same_command_same_bytes(mesh_dataset, file_hashes, tmp_path):
    sb._CACHE.clear()                       # refit the body too
    again = replace(mesh_dataset, out=str(tmp_path / "again"))
    generate(again, progress=False)
    assert file_hashes(Path(again.out)) == file_hashes(Path(mesh_dataset.out))


def test_random_subjects_draw_a_phenotype_that_the_fit_follows():
    cfg = replace(BASE, seed=0)
    i = 8                                   # beyond the 6 named shapes: random_shape + a drawn prior
    prior = sb.subject_prior(cfg, i)
    assert prior == sb.subject_prior(cfg, i) and sb.subject_prior(cfg, 1) is None
    assert prior != sb.subject_prior(replace(cfg, seed=1), i)
    shape = subject_shape(cfg, i)
    for k, (lo, hi) in sb.ADULT_PRIOR_RANGE.items():
        assert lo <= prior[k] <= hi, k
    assert (prior["gender"] > 0.5) == (shape.sex == "female")
    sk = shape.skeleton()
    fits = {}
    for m in (0.25, 0.75):     # the weakly determined muscle / weight split follows the prior
        body = bm.fit_phenotype(sk, shape.mass, shape.sex, prior={**prior, "muscle": m})
        fits[m] = body
        assert abs(body.phenotype["muscle"] - m) < 0.05, body.phenotype     # measured: 0.01, 0.004
        assert 0.95 <= body.volume_l() / shape.mass <= 1.05
        assert body.phenotype["gender"] == prior["gender"]
        assert np.allclose(body.rest_joints, [sk.rest_positions()[sk.index(n)] for n in TC_JOINTS])
    assert fits[0.75].phenotype["weight"] < fits[0.25].phenotype["weight"]   # more muscle, less fat
    with pytest.raises(ValueError, match="not on the side"):
        bm.fit_phenotype(sk, shape.mass, "male", prior={"gender": 0.9})


def test_mesh_masks_draw_a_garment_layers_surfaces(mesh_dataset):
    hum, rig, frames = _frames(mesh_dataset)
    body = sb.subject_body(mesh_dataset, 1)
    _, d = next(frames)
    gq, root = sb.MeshSilhouettes(hum, rig, body).global_pose(d)
    verts = body.pose(gq[None], root[None])[0]
    # an open sheet in front of the chest, facing away from cam1 (two-sided: drawn anyway)
    c = verts.mean(0)
    sheet = np.array([c + [0.4, 0, 0.3], c + [0.4, 0.3, -0.3], c + [0.4, -0.3, -0.3]])
    seen = []

    class Layer:
        def step(self, g, r, v):
            seen.append((g, r, v))
            return [(v, body.faces, False), (sheet, np.array([[0, 1, 2]]), True)]

    got = sb.mesh_masks(rig, body, Layer(), gq, root)
    assert np.array_equal(seen[0][2], verts) and np.array_equal(seen[0][0], gq)
    for k, cam in enumerate(rig):
        tri = rasterize_silhouette(cam, sheet, np.array([[0, 1, 2]])) | rasterize_silhouette(cam, sheet, np.array([[0, 2, 1]]))
        assert np.array_equal(got[k], rasterize_silhouette(cam, verts, body.faces) | tri), k
    assert np.array_equal(sb.mesh_masks(rig, body, None, gq, root)[0], rasterize_silhouette(rig[0], verts, body.faces))
