"""Derive the studio's compact body model from Anny (``pip install 'totalcap[body]'``).

Writes ``humanoid_models/body_anny.npz`` (about 6 MB, CC0 data derived from Anny's
MakeHuman assets): everything :mod:`totalcap.sim.studio.body_mesh` needs to build a
subject's skinned mesh without importing Anny. Anny's first load builds a cache of about
0.8 GB under ``ANNY_CACHE_DIR`` (default ``~/.cache/anny``; 185 s on a loaded 2-core host);
this script pays it once, the studio never does.

What is stored (all in Anny's own frame, Z up, metres, facing -Y, left = +X; the loader
converts to the project frame):

* the adult shape space as a PCA basis: ``mean (V, 3)``, ``basis (R, V, 3)`` (float16) of
  the rest meshes over gender, muscle, weight, height, proportions in [0, 1] and age in
  [0.5, 1] (teen to old), and the linear map from Anny's 624 phenotype blend weights to the
  basis coefficients (``coef_from_weights``, ``coef_offset``);
* the 21 TotalCapture joints as Anny bone heads, linear in the same blend weights
  (``joint_template``, ``joint_from_weights``), and five end-site vertices;
* the blend-weight layout (``mask``: which of the 26 phenotype variations each of the 624
  blend shapes is a product of, ``column_feature``), so the weights can be recomputed;
* the triangles of the body surface (eyes dropped) and Anny's skinning weights summed onto
  the TotalCapture joints, top 4 per vertex.

Usage::

    .venv/bin/python scripts/derive_body_model.py [--out humanoid_models/body_anny.npz] [--rank 80]

It prints the sizes, the basis error on held-out phenotypes and the check of the blend
weights against Anny's own.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

# TotalCapture joint -> the Anny bone whose head is that joint (the spine joints: see SPINE_CHAIN).
JOINT_BONE = {
    "Hips": "root", "Neck": "neck01", "Head": "head",
    "RightShoulder": "clavicle.R", "RightArm": "upperarm01.R", "RightForeArm": "lowerarm01.R",
    "RightHand": "wrist.R",
    "LeftShoulder": "clavicle.L", "LeftArm": "upperarm01.L", "LeftForeArm": "lowerarm01.L", "LeftHand": "wrist.L",
    "RightUpLeg": "upperleg01.R", "RightLeg": "lowerleg01.R", "RightFoot": "foot.R",
    "LeftUpLeg": "upperleg01.L", "LeftLeg": "lowerleg01.L", "LeftFoot": "foot.L",
}


SPINE_CHAIN = ("root", "spine04", "spine03", "spine02", "spine01", "neck01")
"""Anny's trunk bones, pelvis to neck. The TotalCapture spine joints lie on the polyline of their
heads at the arc-length fractions of the default skeleton's Hips -> Neck chain (0.04, 0.10, 0.16,
0.22 of 0.27 of the height), each a fixed blend of two neighbouring heads (so still linear in
the phenotype blend weights)."""


def segment_of(bone: str) -> str:
    """The TotalCapture joint whose body carries Anny bone ``bone`` (its skinning weight goes there)."""
    side = "Left" if bone.endswith(".L") else "Right"
    stem = bone.split(".")[0]
    if stem in ("root", "pelvis", "spine05"):
        return "Hips"
    spine = {"spine04": "Spine", "spine03": "Spine1", "spine02": "Spine2", "spine01": "Spine3", "breast": "Spine3"}
    if stem in spine:
        return spine[stem]
    if stem.startswith("neck"):
        return "Neck"
    if stem in ("clavicle", "shoulder01"):
        return f"{side}Shoulder"
    if stem.startswith("upperarm"):
        return f"{side}Arm"
    if stem.startswith("lowerarm"):
        return f"{side}ForeArm"
    if stem.startswith(("wrist", "metacarpal", "finger")):
        return f"{side}Hand"
    if stem.startswith("upperleg"):
        return f"{side}UpLeg"
    if stem.startswith("lowerleg"):
        return f"{side}Leg"
    if stem.startswith(("foot", "toe")):
        return f"{side}Foot"
    return "Head"  # head, jaw, eyes, face


def blend_weights(model, phen: np.ndarray) -> np.ndarray:
    """Anny's phenotype blend weights ``(N, 624)`` for ``phen (N, 6)`` (its phenotype_labels order)."""
    import torch
    from anny.models.phenotype import phenotype_blendshape_weights
    with torch.no_grad():
        w = phenotype_blendshape_weights(
            torch.as_tensor(phen, dtype=model.dtype), model.phenotype_labels, model.anchors,
            model.stacked_phenotype_blend_shapes_mask, extrapolate=False)
    return w.numpy()


def body_component(V: int, faces: np.ndarray) -> np.ndarray:
    """Vertex mask of the largest connected component of the triangle mesh (the body, not the eyes)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(V, V))
    n, lab = connected_components(g, directed=False)
    sizes = np.bincount(lab)
    print(f"components: {n}, sizes {sorted(sizes.tolist(), reverse=True)}")
    return lab == np.argmax(sizes)


def skin_top4(model, keep: np.ndarray, joints: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Anny's skinning weights summed onto ``joints``, the 4 largest per vertex, renormalized."""
    idx = model.vertex_bone_indices.numpy()[keep]
    w = model.vertex_bone_weights.numpy()[keep]
    seg = np.array([joints.index(segment_of(b)) for b in model.bone_labels])
    dense = np.zeros((len(idx), len(joints)))
    np.add.at(dense, (np.arange(len(idx))[:, None], seg[idx]), w)
    order = np.argsort(-dense, axis=1)[:, :4]
    top = np.take_along_axis(dense, order, axis=1)
    print(f"skin: max joints per vertex {int((dense > 1e-6).sum(1).max())}, "
          f"largest weight dropped by top-4 {float(np.sort(dense, 1)[:, -5].max()):.4f}")
    top = top / top.sum(1, keepdims=True)
    return order.astype(np.uint8), top.astype(np.float32)


def joint_selector(model, heads: np.ndarray, joints: tuple[str, ...]) -> np.ndarray:
    """``(21, B)`` blend of Anny's bone heads giving each TotalCapture joint (one-hot but for the
    spine joints, placed along :data:`SPINE_CHAIN` on the mean shape ``heads (B, 3)``)."""
    from totalcap.sim.core.topology import DEFAULT_PROPORTIONS
    S = np.zeros((len(joints), len(model.bone_labels)))
    for j, bone in JOINT_BONE.items():
        S[joints.index(j), model.bone_labels.index(bone)] = 1.0
    chain = [model.bone_labels.index(b) for b in SPINE_CHAIN]
    p = heads[chain]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    sp = np.cumsum(DEFAULT_PROPORTIONS["spine"])
    total = sp[-1] + DEFAULT_PROPORTIONS["neck"]
    for name, f in zip(("Spine", "Spine1", "Spine2", "Spine3"), sp / total):
        s = f * arc[-1]
        i = int(np.clip(np.searchsorted(arc, s) - 1, 0, len(chain) - 2))
        a = (s - arc[i]) / (arc[i + 1] - arc[i])
        S[joints.index(name), chain[i]], S[joints.index(name), chain[i + 1]] = 1.0 - a, a
    return S


def end_vertices(rest: np.ndarray, joint_pos: np.ndarray, skin_idx, skin_w, joints) -> dict[str, int]:
    """Vertex indices standing for the end sites (Anny frame, facing -Y): the top of the head,
    the hand vertex farthest from the wrist (a fingertip), the most forward foot vertex."""
    def on(j):
        return np.nonzero((skin_idx[:, 0] == joints.index(j)) & (skin_w[:, 0] > 0.9))[0]
    head = on("Head")
    out = {"Head_End": int(head[np.argmax(rest[head, 2])])}
    for side in ("Left", "Right"):
        hand = on(f"{side}Hand")
        d = np.linalg.norm(rest[hand] - joint_pos[joints.index(f"{side}Hand")], axis=1)
        out[f"{side}Hand_End"] = int(hand[np.argmax(d)])
        foot = on(f"{side}Foot")
        out[f"{side}Toe_End"] = int(foot[np.argmin(rest[foot, 1])])
    return out


def derive(rank: int, n_samples: int, seed: int) -> dict:
    import anny
    from anny.models.model_data import PHENOTYPE_VARIATIONS
    from totalcap.sim.core.topology import TC_JOINTS

    t0 = time.time()
    model = anny.Anny(skinning_method="lbs")  # the first load builds Anny's cache (minutes)
    print(f"Anny {anny.__version__} model built in {time.time() - t0:.2f} s (cache warm); labels {model.phenotype_labels}")
    proj = model.phenotype_blendshape_projection.numpy()                  # (624, K)
    B = model.blendshapes.numpy().reshape(proj.shape[1], -1)              # (K, 3V)
    T = model.template_vertices.numpy().reshape(-1)
    faces = model.faces.numpy()
    rng = np.random.default_rng(seed)
    phen = rng.uniform(0.0, 1.0, (n_samples, 6))
    phen[:, model.phenotype_labels.index("age")] = rng.uniform(0.5, 1.0, n_samples)
    W = blend_weights(model, phen)                                        # (N, 624)
    X = (W @ proj) @ B + T
    n_fit = int(0.8 * n_samples)
    mu = X[:n_fit].mean(0)
    _, S, Vt = np.linalg.svd(X[:n_fit] - mu, full_matrices=False)
    E = Vt[:rank]
    keep = body_component(len(T) // 3, faces)
    remap = -np.ones(len(keep), int)
    remap[keep] = np.arange(keep.sum())
    faces_body = faces[np.all(keep[faces], axis=1)]
    coef_from_w = proj @ (B @ E.T)                                        # (624, R)
    coef_off = (T - mu) @ E.T
    E16 = E.astype(np.float16)
    Y = X[n_fit:]
    rec = mu + ((W[n_fit:] @ coef_from_w) + coef_off) @ E16.astype(np.float64)
    err = np.linalg.norm((Y - rec).reshape(len(Y), -1, 3)[:, keep], axis=2)
    print(f"basis rank {rank} (float16): held-out vertex error max {err.max() * 1e3:.2f} mm, "
          f"p99 {np.percentile(err, 99) * 1e3:.3f} mm over {len(Y)} phenotypes")
    heads0 = model.template_bone_heads.numpy()
    hb = model.bone_heads_blendshapes.numpy()
    Jsel = joint_selector(model, heads0 + np.einsum("k,kbc->bc", W[:n_fit].mean(0) @ proj, hb), TC_JOINTS)
    skin_idx, skin_w = skin_top4(model, keep, TC_JOINTS)
    mean_body = mu.reshape(-1, 3)[keep]
    columns = [f for f, labels in PHENOTYPE_VARIATIONS.items() for _ in labels]
    mean_joints = Jsel @ (heads0 + np.einsum("k,kbc->bc", W[:n_fit].mean(0) @ proj, hb))
    ends = end_vertices(mean_body, mean_joints, skin_idx, skin_w, TC_JOINTS)
    return dict(
        mean=mean_body.astype(np.float32),
        basis=E16.reshape(rank, -1, 3)[:, keep],
        coef_from_weights=coef_from_w.astype(np.float32), coef_offset=coef_off.astype(np.float32),
        joint_names=np.array(TC_JOINTS), joint_template=(Jsel @ heads0).astype(np.float32),
        joint_from_weights=np.einsum("wk,jb,kbc->wjc", proj, Jsel, hb).astype(np.float32),
        anny_vertex=np.nonzero(keep)[0].astype(np.int32), joint_selector=Jsel.astype(np.float32),
        end_names=np.array(list(ends)), end_vertex=np.array(list(ends.values()), np.int32),
        faces=remap[faces_body].astype(np.int32), skin_index=skin_idx, skin_weight=skin_w,
        mask=model.stacked_phenotype_blend_shapes_mask.numpy().astype(np.uint8),
        column_feature=np.array(columns), phenotype_labels=np.array(model.phenotype_labels),
        anny_version=np.array(anny.__version__), age_range=np.array([0.5, 1.0]),
        singular_values=S[: rank + 20].astype(np.float32),
    ), (model, phen[n_fit:n_fit + 8], W[n_fit:n_fit + 8])


def check_against_anny(out_path: Path, model, phen: np.ndarray, W: np.ndarray) -> None:
    """The stored data, read by the studio's loader, against Anny's own rest meshes and joints."""
    import torch
    from totalcap.sim.studio import body_mesh as bm
    data = bm.load_body_data(out_path)
    w_ours = np.stack([bm.phenotype_blend_weights(data, dict(zip(data.phenotype_labels, p))) for p in phen])
    print(f"blend weights vs Anny: max |diff| {np.abs(w_ours - W).max():.2e}")
    with torch.no_grad():
        out = model(phenotype_kwargs=torch.as_tensor(phen, dtype=model.dtype))
    with np.load(out_path) as z:
        Jsel, kept = z["joint_selector"].astype(float), z["anny_vertex"]
    heads = np.einsum("jb,nbc->njc", Jsel, out["rest_bone_heads"].numpy()) @ bm.ANNY_TO_PROJECT.T
    rest = out["rest_vertices"].numpy()[:, kept] @ bm.ANNY_TO_PROJECT.T
    for k, p in enumerate(phen):
        ph = dict(zip(data.phenotype_labels, p))
        v, j = bm.rest_shape(data, ph)
        print(f"  phenotype {np.round(p, 2)}: joints {np.abs(j - heads[k]).max() * 1e3:.3f} mm, "
              f"vertices {np.linalg.norm(v - rest[k], axis=1).max() * 1e3:.3f} mm, "
              f"volume {bm.mesh_volume(v, data.faces) * 1e3:.1f} L")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "humanoid_models" / "body_anny.npz")
    ap.add_argument("--rank", type=int, default=80)
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    t0 = time.time()
    arrays, (model, phen, W) = derive(args.rank, args.samples, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB; V={len(arrays['mean'])}, "
          f"F={len(arrays['faces'])}) in {time.time() - t0:.1f} s")
    check_against_anny(args.out, model, phen, W)


if __name__ == "__main__":
    main()
