"""Coverage-guided fuzzing of the BVH reader and of the features of what it reads (atheris).

    .venv/bin/python fuzz/make_corpus.py                       # seeds from ../shared/spec/clips
    .venv/bin/python fuzz/fuzz_bvh.py fuzz/corpus/bvh -max_len=8192 -max_total_time=300

Any exception other than MotionFileError is a crash (see fuzz/README.md).
"""

from __future__ import annotations

import os
import sys

import atheris

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

with atheris.instrument_imports(include=["mocapsearch"]):
    from mocapsearch.core.bvh import parse_bvh
    from mocapsearch.core.errors import MotionFileError
    import mocapsearch.core.features  # noqa: F401 - instrumented too
    import mocapsearch.core.roles  # noqa: F401
    import mocapsearch.core.skeleton  # noqa: F401
    import mocapsearch.core.similarity  # noqa: F401

import _common  # noqa: E402


def TestOneInput(data: bytes) -> None:
    try:
        try:
            clip = parse_bvh(data, "fuzz.bvh")
        except MotionFileError as exc:
            assert str(exc).startswith("fuzz.bvh"), str(exc)
            assert len(str(exc)) < 1000, f"a {len(str(exc))}-character message"
            return
        _common.check_clip(clip)
    except Exception as exc:  # noqa: BLE001 - every other exception is a finding
        _common.crashed(data, exc)


def main() -> None:
    atheris.Setup(sys.argv, TestOneInput)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
