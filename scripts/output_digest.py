"""Digest of what a fixed set of commands writes: the check that a refactor changes no output.

    python scripts/output_digest.py --out /tmp/digest_new            # this checkout
    PYTHONPATH=/path/to/other/_pkg python scripts/output_digest.py --out /tmp/digest_old
    diff /tmp/digest_old/digest.txt /tmp/digest_new/digest.txt

``TOTALCAP_SHARED`` names the shared folder (default: the one beside the repository).
Each command runs in a fresh subprocess of the same interpreter (``python -m totalcap.cli``
semantics through :func:`totalcap.cli.main`), in its own folder under ``--out``; then every file
it wrote is hashed (sha256) and its printed output is kept too (``*.stdout``, timings and
progress bars removed). ``digest.txt`` lists ``sha256  path`` for every file, sorted. The set
covers the procedural library as BVH, a kinematic and a physics generation of procedural and
real BVH motion, ``inspect --json --physics``, and ``evaluate`` with the bundled model.
``--quick`` leaves out the physics generation and the evaluation.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import re
import subprocess
import sys
from pathlib import Path

SHARED_BVH = Path(os.environ.get("TOTALCAP_SHARED", Path(__file__).resolve().parents[2] / "shared")) / "data" / "bvh"


def commands(quick: bool) -> list[tuple[str, list[str]]]:
    bvh = SHARED_BVH / "cmu_131_01_start_walk_stop.bvh"
    cmds = [
        ("motions", ["motions", "--out", "{d}/lib", "--seed", "1", "--seconds", "4"]),
        ("gen_kin", ["generate", "--motions", "procedural", "--sequences", "walking1,acting1",
                     "--subjects", "1", "--max-frames", "30", "--seed", "3", "--out", "{d}/data",
                     "--no-progress", "--resolution", "160x90"]),
    ]
    if bvh.exists():
        cmds.append(("gen_bvh", ["generate", "--motions", str(bvh), "--subjects", "1", "--max-frames", "30",
                                 "--seed", "4", "--out", "{d}/data", "--no-progress", "--resolution", "160x90"]))
        cmds.append(("inspect", ["inspect", str(bvh), "--json"]))
    if not quick:
        cmds.append(("gen_phys", ["generate", "--motions", "procedural", "--sequences", "walking2",
                                  "--subjects", "1", "--max-frames", "40", "--seed", "5", "--physics",
                                  "--out", "{d}/data", "--no-progress", "--resolution", "160x90"]))
        if bvh.exists():
            cmds.append(("inspect_phys", ["inspect", str(bvh), "--json", "--physics"]))
        cmds.append(("evaluate", ["evaluate", "--data", "{root}/gen_kin/data", "--model", "bundled",
                                  "--split", "all", "--json", "{d}/results.json"]))
    return cmds


_VOLATILE = re.compile(r"(\d+(\.\d+)?\s*(s|ms|frames?/s|it/s)\b)|(\r[^\n]*)")


def run(out: Path, quick: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, argv in commands(quick):
        d = out / name
        d.mkdir(exist_ok=True)
        argv = [a.format(d=d, root=out) for a in argv]
        code = "import sys; from totalcap.cli import main; sys.exit(main(sys.argv[1:]))"
        p = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                           env={**os.environ, "PYTHONHASHSEED": "0"})
        (d / "exit_status").write_text(f"{p.returncode}\n")
        stdout = _VOLATILE.sub("", p.stdout.replace(str(out), "OUT"))
        (d / "cmd.stdout").write_text(stdout)
        print(f"{name}: exit {p.returncode}", flush=True)
        if p.returncode:
            print(p.stderr[-2000:], file=sys.stderr)
    lines = []
    for f in sorted(out.rglob("*")):
        if f.is_file() and f.name != "digest.txt":
            lines.append(f"{hashlib.sha256(f.read_bytes()).hexdigest()}  {f.relative_to(out)}")
    (out / "digest.txt").write_text("\n".join(lines) + "\n")
    print(f"{len(lines)} files -> {out / 'digest.txt'}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--quick", action="store_true", help="no physics generation, no evaluation")
    args = ap.parse_args()
    run(args.out, args.quick)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
