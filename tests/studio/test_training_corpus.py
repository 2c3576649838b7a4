"""scripts/make_training_corpus.py on tiny ASF/AMC clips written by the test: every clip and its
augmented copies written as BVH that generate plans, sources.json with each source's licence
and each file's augmentation, the same bytes for the same seed, NC/ND and unlisted sources
refused; and (slow) three HDM05 clips when /work/corpus/hdm05 is there."""
import json
import shutil
from pathlib import Path

import pytest

from tests.conftest import load_script
from tests.formats.test_asf_amc import _write_cmu

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "make_training_corpus.py"
HDM05 = Path("/work/corpus/hdm05")


@pytest.fixture(scope="module")
def mtc():
    return load_script("make_training_corpus")


def _corpus(root: Path, licence: str = "CC-BY-SA-3.0", frames: int = 48) -> tuple[Path, Path]:
    """Three CMU-like clips under ``root/mocap/{a,b,c}`` (one ASF + AMC each) and a JSON licence file."""
    for k, sub in enumerate("abc"):
        d = root / "mocap" / sub
        d.mkdir(parents=True)
        _write_cmu(d, T=frames, seed=k)
    lic = root / "licences.json"
    lic.write_text(json.dumps({"sources": [{"name": "tiny", "path": "mocap", "licence": licence,
                                            "url": "test", "attribution": "the test"}]}))
    return root / "mocap", lic


def test_writes_clips_and_sources(tmp_path, mtc, capsys, file_hashes):
    corpus, lic = _corpus(tmp_path)
    out = tmp_path / "out"
    assert mtc.main(["--corpus", str(corpus), "--licences", str(lic), "--out", str(out), "--variants", "2"]) == 0
    assert "3 clips" in capsys.readouterr().out
    doc = json.loads((out / "sources.json").read_text())
    assert doc["format"] == "totalcap-corpus/1" and doc["sources"][0]["licence"] == "CC-BY-SA-3.0"
    assert doc["totals"]["source_clips"] == 3 and doc["totals"]["clips"] == 9 and not doc["skipped"]
    for c in doc["clips"]:
        assert (out / c["file"]).is_file() and c["licence"] == "CC-BY-SA-3.0" and c["bundled_model"]
        assert c["source_clip"] in ("a/07_01.amc", "b/07_01.amc", "c/07_01.amc") and len(c["sha256"]) == 64
        if c["file"].endswith(("_aug1.bvh", "_aug2.bvh")):
            assert "time_warp" in [o["op"] for o in c["augmentation"]]
        else:
            assert c["augmentation"] == []
    # what generate would play: every written clip, retargetable
    from totalcap.sim.studio.generate import GenerateConfig, plan_shards

    shards, skipped = plan_shards(GenerateConfig(motions=(str(out / "clips"),), subjects=1))
    assert len(shards) == 9 and not skipped
    # the same seed, the same bytes
    again = tmp_path / "again"
    assert mtc.main(["--corpus", str(corpus), "--licences", str(lic), "--out", str(again), "--variants", "2"]) == 0
    assert file_hashes(out) == file_hashes(again)


def test_refuses_nc_nd_and_unlisted_sources(tmp_path, mtc, capsys):
    corpus, lic = _corpus(tmp_path, licence="CC-BY-NC-4.0", frames=24)
    out = tmp_path / "out"
    args = ["--corpus", str(corpus), "--licences", str(lic), "--out", str(out), "--variants", "0"]
    assert mtc.main(args) == 2
    assert "non-commercial or no-derivatives" in capsys.readouterr().err and not out.exists()
    assert mtc.main(args + ["--allow-nc"]) == 0
    doc = json.loads((out / "sources.json").read_text())
    assert doc["totals"]["clips"] == 3 and not any(c["bundled_model"] for c in doc["clips"])
    assert mtc.restricted("CC BY-NC-ND 4.0") and mtc.restricted("cc-by-nd-4.0")
    assert not mtc.restricted("CC-BY-SA-3.0") and not mtc.restricted("CMU-free-for-all-uses")
    lic.write_text(json.dumps({"sources": [{"path": "elsewhere", "licence": "CC0-1.0"}]}))
    assert mtc.main(args) == 2
    assert "no licence entry covers it" in capsys.readouterr().err
    lic.write_text(json.dumps({"sources": [{"path": "mocap"}]}))
    assert mtc.main(args) == 2
    assert "needs 'path' and 'licence'" in capsys.readouterr().err


def test_the_asf_of_a_clip_among_several(tmp_path, mtc):
    for n in ("HDM_mm.asf", "HDM_tr.asf", "HDM_mm_kick_001_120.amc"):
        (tmp_path / n).write_text("")
    assert mtc.skeleton_file(tmp_path / "HDM_mm_kick_001_120.amc").name == "HDM_mm.asf"
    assert mtc.skeleton_file(tmp_path / "other_01.amc") is None


@pytest.mark.slow
def test_three_hdm05_clips(tmp_path, mtc):
    if not HDM05.is_dir():
        pytest.skip(f"{HDM05} is absent (the test/ folder of github.com/zhangchi8620/JointLearning-HDM05)")
    corpus = tmp_path / "hdm05" / "test" / "1"
    corpus.mkdir(parents=True)
    src = HDM05 / "test" / "1"
    for f in [src / "HDM_mm.asf", src / "HDM_tr.asf"] + sorted(src.glob("HDM_tr_*.amc"))[:1] + \
            sorted(src.glob("HDM_mm_*.amc"))[:2]:
        shutil.copy(f, corpus / f.name)
    lic = SCRIPT.parent / "corpus_licences.json"
    out = tmp_path / "out"
    assert mtc.main(["--corpus", str(tmp_path / "hdm05"), "--licences", str(lic), "--out", str(out),
                     "--variants", "2"]) == 0
    doc = json.loads((out / "sources.json").read_text())
    assert doc["totals"]["source_clips"] == 3 and doc["totals"]["clips"] == 9 and not doc["skipped"]
    assert {c["licence"] for c in doc["clips"]} == {"CC-BY-SA-3.0"}
