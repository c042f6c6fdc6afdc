"""1 vs 2 torch threads for both generators on 20 s and 60 s of speech: one JSON line per case
(median, min, max of --repeats runs and the load average at the end). Its table is the "Threads"
section of docs/reports/BENCHMARK.md, which decided core.threads.DEFAULT_THREADS.

    python scripts/measure_threads.py --condition shared --repeats 3 > threads.jsonl
"""
import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from core.pipeline.generate import generate  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--audio", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "voices"
                                               / "en_m_jfk_inaugural1961.wav"))
    parser.add_argument("--condition", default="shared", help="label of the machine's load for the table")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    import torch

    from core.speech.audio import SAMPLE_RATE, load_audio
    from core.models.generator import load_generator

    speech = load_audio(args.audio)
    for kind in ("diffusion", "flow"):
        generator = load_generator(kind)
        for seconds in (20, 60):
            n = seconds * SAMPLE_RATE
            audio = np.tile(speech, -(-n // len(speech)))[:n]
            for threads in (1, 2):
                times = []
                for repeat in range(args.repeats):
                    start = time.perf_counter()
                    generate(generator, audio, seed=repeat, threads=threads)
                    times.append(time.perf_counter() - start)
                print(json.dumps(dict(condition=args.condition, kind=kind, seconds=seconds, threads=threads,
                                      median=round(statistics.median(times), 3), min=round(min(times), 3),
                                      max=round(max(times), 3),
                                      load=open("/proc/loadavg").read().split()[0])), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
