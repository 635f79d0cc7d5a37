"""Write the seed corpora of the fuzz harnesses from the spec clips (../shared/spec/clips).

    .venv/bin/python fuzz/make_corpus.py [--clips DIR] [--out fuzz/corpus]

For each clip: short versions of it (its hierarchy with the first 1 and 3 frames), so the
fuzzer starts from small inputs; for ASF/AMC the same clips written by
``write_asf_amc``, each as one input (ASF, ``#%%AMC%%`` line, AMC). The corpus folders are
generated (and git-ignored): the clips are not copied into the repository.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_CLIPS = HERE.parent.parent / "shared" / "spec" / "clips"
SEPARATOR = b"\n#%%AMC%%\n"


def short_versions(data: bytes, frames=(1, 3)) -> dict[str, bytes]:
    lines = data.split(b"\n")
    m = next(i for i, ln in enumerate(lines) if ln.strip() == b"MOTION")
    first = m + 3
    out = {}
    for n in frames:
        head = lines[:m + 1] + [b"Frames: %d" % n, lines[m + 2]]
        out[f"{n}f"] = b"\n".join(head + lines[first:first + n]) + b"\n"
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--clips", type=Path, default=DEFAULT_CLIPS)
    p.add_argument("--out", type=Path, default=HERE / "corpus")
    args = p.parse_args(argv)
    from mocapsearch.core.asf import write_asf_amc
    from mocapsearch.core.bvh import parse_bvh

    clips = sorted(args.clips.glob("*.bvh"))
    if not clips:
        print(f"no .bvh clips in {args.clips}", file=sys.stderr)
        return 2
    bvh_dir, asf_dir = args.out / "bvh", args.out / "asf"
    bvh_dir.mkdir(parents=True, exist_ok=True)
    asf_dir.mkdir(parents=True, exist_ok=True)
    for path in clips:
        data = path.read_bytes()
        for tag, short in short_versions(data).items():
            (bvh_dir / f"{path.stem}-{tag}.bvh").write_bytes(short)
            clip = parse_bvh(short, path.name)
            with tempfile.TemporaryDirectory() as tmp:
                asf, amc = os.path.join(tmp, "x.asf"), os.path.join(tmp, "x.amc")
                try:
                    write_asf_amc(clip, asf, amc, precision=8)
                except ValueError as exc:  # a rig ASF cannot express
                    print(f"{path.name}: no ASF/AMC seed ({exc})", file=sys.stderr)
                    continue
                pair = Path(asf).read_bytes() + SEPARATOR + Path(amc).read_bytes()
            (asf_dir / f"{path.stem}-{tag}.asfamc").write_bytes(pair)
    n_bvh, n_asf = len(list(bvh_dir.iterdir())), len(list(asf_dir.iterdir()))
    print(f"{n_bvh} BVH seeds in {bvh_dir}, {n_asf} ASF/AMC seeds in {asf_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
