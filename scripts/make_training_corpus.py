"""A training corpus from folders of mocap clips: retargeted, augmented, written as BVH with its licences.

    python scripts/make_training_corpus.py --licences scripts/corpus_licences.json \\
        [--corpus /work/corpus/hdm05] [--out corpus_out] [--variants 4] [--seed 0] [--allow-nc]
    totalcap generate --motions corpus_out/clips --subjects 5 ...     # then train on that dataset

Every ``*.bvh`` and ``*.amc`` (an AMC's skeleton is the ASF beside it) under each ``--corpus``
folder is loaded onto the TotalCapture skeleton of a 1.75 m body
(:func:`totalcap.sim.studio.sources.load_motion`: cleaned, retargeted, 60 fps, grounded) and written
as a BVH file with ``--variants`` augmented copies
(:func:`totalcap.sim.studio.augment.augment_clip`: splices with other clips of the corpus, time
warps 0.8-1.25x, mirrors, joint perturbations inside the limits), each clip's randomness from
``SeedSequence([seed, crc32(its path)])``. ``OUT/sources.json`` records every source clip (its
sha256), its source and licence, and every written file's augmentation. The feet of the augmented
clips are planted on the floor when ``totalcap generate`` loads them (``--ground-contact on``,
the default: :func:`totalcap.sim.studio.ground_contact.plant_motion` on each subject's humanoid).

Licences: ``--licences`` is a JSON file ``{"sources": [{"name", "path", "licence", "url",
"attribution"}]}`` or a CSV with those columns; ``path`` is a folder, absolute or a relative
fragment (``hdm05`` holds every clip with a folder of that name above it), and a clip belongs to
the source with the longest ``path`` holding it. A clip of
no listed source, or of a source whose licence forbids commercial use or derivative works (an
``NC`` or ``ND`` term, e.g. CC BY-NC 4.0), is refused (exit status 2) unless ``--allow-nc``, which
marks those clips ``"bundled_model": false``: the bundled model is trained only on clips that may
be redistributed as trained weights.

Where to get the motion (it stays outside the repository):

* HDM05 subset (288 ASF/AMC clips in ``train/`` and ``test/``, ~10 min at 120 Hz, CC BY-SA 3.0):
  the GitHub repository ``zhangchi8620/JointLearning-HDM05`` (149 MB), e.g. cloned into
  ``/work/corpus/hdm05``; its AMC files are Latin-1 and several ASF skeletons share a folder,
  both handled here.
* CMU Graphics Lab Motion Capture Database (free for all uses): any of its BVH conversions
  (0.8-1.1 GB), pointed at with another ``--corpus`` and a licence entry.

Prints the clip and second counts before and after augmentation and the time taken. Exit status 2
for a bad licence file, a refused clip or no clip at all.
"""
from __future__ import annotations

import argparse
import csv
import json
import re
import sys
import time
import zlib
from pathlib import Path

import numpy as np

DEFAULT_CORPUS = "/work/corpus/hdm05"
FORMAT = "totalcap-corpus/1"
_RESTRICTED = re.compile(r"(^|[^A-Z])(NC|ND)([^A-Z]|$)")


def restricted(licence: str) -> bool:
    """Whether ``licence`` (an SPDX-like name: 'CC-BY-NC-4.0', 'CC BY-SA 3.0') has a non-commercial
    (NC) or no-derivatives (ND) term."""
    return bool(_RESTRICTED.search(licence.upper()))


def read_licences(path: Path) -> list[dict]:
    """The licence entries of ``path`` (JSON or CSV, see the module docstring), their ``path``
    resolved; raises :class:`~totalcap.sim.core.errors.FormatError` naming a bad entry."""
    from totalcap.sim.core.errors import FormatError

    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".csv":
        rows = list(csv.DictReader(text.splitlines()))
        base_line = 2
    else:
        try:
            rows = json.loads(text).get("sources")
        except (json.JSONDecodeError, AttributeError) as e:
            raise FormatError(path, None, f"not a licence file ({e})") from None
        base_line = None
        if not isinstance(rows, list):
            raise FormatError(path, None, "expected {\"sources\": [...]}")
    out = []
    for k, r in enumerate(rows):
        line = base_line + k if base_line else None
        if not isinstance(r, dict) or not r.get("path") or not r.get("licence"):
            raise FormatError(path, line, f"source {k + 1}: needs 'path' and 'licence'")
        p = Path(r["path"]).expanduser()
        out.append({"name": r.get("name") or p.name, "path": str(p.resolve() if p.is_absolute() else p),
                    "licence": str(r["licence"]), "url": r.get("url", ""), "attribution": r.get("attribution", "")})
    return out


def _covers(path: str, clip: Path) -> bool:
    """Whether the folder ``path`` holds ``clip``: an absolute folder above it, or a relative one
    (``hdm05``, ``cmu/bvh``) whose parts appear, in order, among the folders above it."""
    p = Path(path)
    if p.is_absolute():
        return p in clip.parents
    parts, above = p.parts, clip.parent.parts
    return any(above[i:i + len(parts)] == parts for i in range(len(above) - len(parts) + 1))


def source_of(clip: Path, sources: list[dict]) -> dict | None:
    """The entry of ``sources`` with the longest ``path`` holding ``clip`` (None if none does)."""
    c = clip.resolve()
    best = None
    for s in sources:
        if _covers(s["path"], c) and (best is None or len(Path(s["path"]).parts) > len(Path(best["path"]).parts)):
            best = s
    return best


def find_clips(folders) -> list[Path]:
    """Every ``*.bvh`` / ``*.amc`` under ``folders`` (sorted, each once)."""
    seen, out = set(), []
    for f in folders:
        f = Path(f)
        files = [f] if f.is_file() else sorted(q for q in f.rglob("*") if q.suffix.lower() in (".bvh", ".amc"))
        for q in files:
            if q.resolve() not in seen:
                seen.add(q.resolve())
                out.append(q)
    return out


def plan(clips: list[Path], sources: list[dict], allow_nc: bool) -> tuple[list[tuple[Path, dict]], list[str]]:
    """``(clips with their source, refusals)``: a refusal is a sentence naming the clip or source."""
    kept, refused, nc = [], [], set()
    for c in clips:
        s = source_of(c, sources)
        if s is None:
            refused.append(f"{c}: no licence entry covers it")
        elif restricted(s["licence"]) and not allow_nc:
            nc.add(f"source {s['name']} ({s['licence']}): non-commercial or no-derivatives licence, kept out of "
                   "the bundled model's training set (--allow-nc to use it anyway, not for the bundled model)")
        else:
            kept.append((c, s))
    return kept, refused + sorted(nc)


def _clip_rng(seed: int, rel: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(rel.encode())]))


def _rel(clip: Path, source: dict) -> str:
    """``clip``'s path below its source's folder (``test/1/HDM_mm_kick_001_120.amc``)."""
    c, parts = clip.resolve(), Path(source["path"]).parts
    if Path(source["path"]).is_absolute():
        return c.relative_to(source["path"]).as_posix()
    above = c.parts
    for i in range(len(above) - len(parts), -1, -1):
        if above[i:i + len(parts)] == parts:
            return Path(*above[i + len(parts):]).as_posix()
    return c.name


def skeleton_file(amc: Path) -> Path | None:
    """The ASF of an AMC clip among several beside it: the one whose name is the longest prefix
    of the clip's (HDM05's ``HDM_mm_kick_001_120.amc`` -> ``HDM_mm.asf``); None if none is."""
    cands = [a for a in sorted(amc.parent.glob("*.[aA][sS][fF]")) if amc.stem.startswith(a.stem + "_")]
    return max(cands, key=lambda a: len(a.stem)) if cands else None


def _read(clip: Path):
    """``clip`` as a Motion (:func:`totalcap.sim.formats.asf_amc.read_motion_file`; an AMC with the
    ASF of :func:`skeleton_file` when there is one; the reader decodes HDM05's Latin-1 headers)."""
    from totalcap.sim.formats.asf_amc import read_motion_file

    asf = skeleton_file(clip) if clip.suffix.lower() == ".amc" else None
    return read_motion_file(asf, amc=clip) if asf else read_motion_file(clip)


def make_corpus(kept: list[tuple[Path, dict]], out: Path, variants: int, seed: int, log=print) -> dict:
    """Load, augment and write ``kept`` under ``out/clips/<source>/``; returns the sources.json record."""
    from totalcap.sim.core.errors import FormatError, UserError, file_sha256
    from totalcap.sim.core.topology import default_skeleton
    from totalcap.sim.formats.bvh import write_bvh
    from totalcap.sim.studio.augment import augment_clip
    from totalcap.sim.studio.sources import load_motion

    skel = default_skeleton(1.75)
    loaded, skipped = [], []
    for c, s in kept:
        try:
            m, _ = load_motion(_read(c), skel)
        except (FormatError, UserError, ValueError, OSError) as e:
            skipped.append({"source_clip": str(c), "error": str(e)})
            continue
        loaded.append((c, s, m))
    motions = [m for _, _, m in loaded]
    clips = []
    for i, (c, s, m) in enumerate(loaded):
        rel = _rel(c, s)
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(rel).with_suffix("").as_posix().replace("/", "__"))
        folder = out / "clips" / re.sub(r"[^A-Za-z0-9_.-]+", "_", s["name"])
        folder.mkdir(parents=True, exist_ok=True)
        base = {"source_clip": rel, "source": s["name"], "licence": s["licence"], "sha256": file_sha256(c),
                "bundled_model": not restricted(s["licence"])}
        others = motions[:i] + motions[i + 1:]
        rng = _clip_rng(seed, f"{s['name']}/{rel}")
        for v in [m] + list(augment_clip(m, rng, variants, others=others)):
            name = stem if v is m else f"{stem}_aug{v.name.rsplit('_aug', 1)[1]}"
            write_bvh(folder / f"{name}.bvh", v)
            clips.append({**base, "file": str((folder / f"{name}.bvh").relative_to(out)), "frames": v.num_frames,
                          "seconds": round(v.duration, 4), "augmentation": v.meta.get("augmentation", [])})
        log(f"{rel}: {m.duration:.1f} s, {variants} variants")
    return {"clips": clips, "skipped": skipped}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--corpus", action="append", default=None,
                    help=f"folder of BVH / ASF+AMC clips (repeatable; default {DEFAULT_CORPUS})")
    ap.add_argument("--licences", required=True, help="JSON or CSV: each source's folder and licence")
    ap.add_argument("--out", default="corpus_out", help="output folder (clips/ and sources.json)")
    ap.add_argument("--variants", type=int, default=4, help="augmented copies per clip (default 4)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--allow-nc", action="store_true",
                    help="use non-commercial / no-derivatives sources too (marked, not for the bundled model)")
    ap.add_argument("--max-clips", type=int, default=None, help="only the first N clips (a quick look)")
    a = ap.parse_args(argv)
    from totalcap.sim.core.errors import FormatError, atomic_write_text

    t0 = time.perf_counter()
    folders = a.corpus or [DEFAULT_CORPUS]
    missing = [f for f in folders if not Path(f).exists()]
    if missing:
        print(f"error: corpus folder(s) {', '.join(missing)} not found; see the module docstring for where to "
              "get HDM05 or CMU", file=sys.stderr)
        return 2
    try:
        sources = read_licences(Path(a.licences))
    except (FormatError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    clips = find_clips(folders)[:a.max_clips]
    kept, refused = plan(clips, sources, a.allow_nc)
    if refused:
        print("error: refused:\n  " + "\n  ".join(refused), file=sys.stderr)
        return 2
    if not kept or a.variants < 0:
        print("error: no clip to use" if not kept else "error: --variants must be >= 0", file=sys.stderr)
        return 2
    out = Path(a.out)
    rec = make_corpus(kept, out, a.variants, a.seed)
    orig = [c for c in rec["clips"] if not c["augmentation"]]
    totals = {"source_clips": len(orig), "source_seconds": round(sum(c["seconds"] for c in orig), 2),
              "clips": len(rec["clips"]), "seconds": round(sum(c["seconds"] for c in rec["clips"]), 2),
              "skipped": len(rec["skipped"]), "elapsed_s": round(time.perf_counter() - t0, 1)}
    used = sorted({c["source"] for c in rec["clips"]})
    doc = {"format": FORMAT, "seed": a.seed, "variants": a.variants, "skeleton": "default_skeleton(1.75)",
           "fps": 60.0, "sources": [s for s in sources if s["name"] in used], **rec,
           "totals": {k: v for k, v in totals.items() if k != "elapsed_s"}}
    atomic_write_text(out / "sources.json", json.dumps(doc, indent=1) + "\n")
    print(f"{totals['source_clips']} clips, {totals['source_seconds']:.0f} s -> {totals['clips']} clips, "
          f"{totals['seconds']:.0f} s after augmentation ({totals['skipped']} skipped) in {totals['elapsed_s']:.0f} s; "
          f"{out / 'sources.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
