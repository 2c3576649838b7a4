"""Copy a trained model into the package as the bundled model, with inference settings changed.

    python scripts/ship_bundled.py --model W/model [--set imu_root=contact ...] [--sources W/corpus_train/sources.json]
        [--out humanoid_models/bundled]

``--set KEY=VALUE`` changes one :class:`totalcap.estimator.model.EstimatorConfig` field (inference
only: no weight changes; VALUE is read as JSON, else kept as a string). Every change is recorded in
the model's ``meta["inference_overrides"]`` (with the values trained with), so the model card's
figures can be traced to the settings. ``--sources`` (the ``sources.json`` of
``scripts/make_training_corpus.py``) writes ``training_sources.json`` beside the model: every source
with its licence and attribution, and every source clip (name, licence, sha256) once, however many
augmented copies were trained on. Exit status 2 with one message on a missing model or an
unknown field.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, fields, replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def parse_setting(text: str) -> tuple[str, object]:
    """``'imu_root=contact'`` -> ``('imu_root', 'contact')``; the value as JSON when it parses."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ValueError(f"--set {text!r}: expected KEY=VALUE")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def compact_sources(doc: dict) -> dict:
    """The sources and the distinct source clips of a corpus ``sources.json`` (no augmented copies)."""
    try:
        clips = {c["source_clip"]: {"clip": c["source_clip"], "source": c["source"], "licence": c["licence"],
                                    "sha256": c["sha256"]} for c in doc["clips"]}
        return {"format": "totalcap-training-sources-1", "sources": doc["sources"],
                "clips": [clips[k] for k in sorted(clips)]}
    except (KeyError, TypeError) as e:
        raise ValueError(f"not a corpus sources.json (missing {e})") from None


def ship(model_dir: str, out: Path, settings: list[str], sources: Path | None = None):
    from totalcap.estimator.model import EstimatorConfig, TotalCaptureModel
    from totalcap.sim.core.errors import UserError

    model = TotalCaptureModel.load(model_dir)
    known = {f.name for f in fields(EstimatorConfig)}
    changes = dict(parse_setting(s) for s in settings)
    unknown = sorted(set(changes) - known)
    if unknown:
        raise UserError(f"--set: unknown EstimatorConfig field(s) {', '.join(unknown)}")
    before = asdict(model.config)
    model.config = replace(model.config, **changes)
    model.meta = {**model.meta, "inference_overrides": {k: {"trained": before[k], "shipped": v}
                                                        for k, v in changes.items()}}
    compact = None
    if sources is not None:
        try:
            compact = compact_sources(json.loads(Path(sources).read_text()))
        except (OSError, json.JSONDecodeError, ValueError) as e:
            raise UserError(f"{sources}: {e}") from None
    out.mkdir(parents=True, exist_ok=True)
    if compact is not None:
        (out / "training_sources.json").write_text(json.dumps(compact, indent=1, ensure_ascii=False) + "\n")
    return model.save(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="the trained model's directory (or model.pt)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an EstimatorConfig field to change (repeatable)")
    ap.add_argument("--sources", type=Path, help="the training corpus's sources.json (make_training_corpus.py)")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "humanoid_models" / "bundled")
    a = ap.parse_args(argv)
    from totalcap.sim.core.errors import UserError
    try:
        path = ship(a.model, a.out, a.set, a.sources)
    except (UserError, ValueError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
