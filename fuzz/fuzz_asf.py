"""Coverage-guided fuzzing of the ASF/AMC reader (atheris).

One input holds both files: the ASF, then a line ``#%%AMC%%``, then the AMC (an input
without that line is an ASF alone). The seeds (``fuzz/make_corpus.py``) are the spec clips
written as ASF/AMC.

    .venv/bin/python fuzz/fuzz_asf.py fuzz/corpus/asf -max_len=16384 -max_total_time=300

Any exception other than MotionFileError is a crash (see fuzz/README.md).
"""

from __future__ import annotations

import os
import sys

import atheris

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

with atheris.instrument_imports(include=["mocapsearch"]):
    from mocapsearch.core.asf import CMU_FRAME_TIME, parse_amc, parse_asf
    from mocapsearch.core.errors import MotionFileError
    from mocapsearch.core.skeleton import Clip
    import mocapsearch.core.features  # noqa: F401
    import mocapsearch.core.roles  # noqa: F401

import _common  # noqa: E402

SEPARATOR = b"\n#%%AMC%%\n"


def TestOneInput(data: bytes) -> None:
    asf_bytes, sep, amc_bytes = data.partition(SEPARATOR)
    try:
        try:
            asf = parse_asf(asf_bytes, "fuzz.asf")
            if not sep:
                return
            motion = parse_amc(amc_bytes, "fuzz.amc", asf)
        except MotionFileError as exc:
            assert str(exc).startswith(("fuzz.asf", "fuzz.amc")), str(exc)
            assert len(str(exc)) < 1000, f"a {len(str(exc))}-character message"
            return
        _common.check_clip(Clip(asf.skeleton, motion, CMU_FRAME_TIME, path="fuzz.amc", source_format="asf"))
    except Exception as exc:  # noqa: BLE001 - every other exception is a finding
        _common.crashed(data, exc)


def main() -> None:
    atheris.Setup(sys.argv, TestOneInput)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
