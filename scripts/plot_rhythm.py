"""Figure for docs/VOICES_RHYTHM.md: wrist speed and height over one unseen voice, with and
without the speech rhythm (core/pipeline/rhythm.py), the VAD's pauses shaded.

    .venv/bin/python scripts/plot_rhythm.py [VOICE.wav] [--out docs/evaluation/rhythm_wrists.png]
"""
import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.speech.audio import load_audio  # noqa: E402
from core.evaluation import voices as V  # noqa: E402
from core.models.generator import load_generator  # noqa: E402
from core.paths import DEFAULT_DATA  # noqa: E402
from core.pipeline.generate import generate
from core.speech.vad import PAUSE_MIN_S  # noqa: E402


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("voice", nargs="?", default=str(DEFAULT_DATA / "voices" / "fr_f_fleurs_fr-fr_01.wav"))
    parser.add_argument("--out", default="docs/evaluation/rhythm_wrists.png")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    audio = load_audio(args.voice)
    fig, axes = plt.subplots(4, 1, figsize=(11, 8.5), sharex=True)
    for row, kind in enumerate(("diffusion", "flow")):
        generator = load_generator(kind)
        for label, options, style in (("model alone", dict(pause_calm=0.0, emphasis=0.0), dict(color="0.6")),
                                      ("with speech rhythm (default)", {}, dict(color="C3"))):
            take = V.take_of(generate(generator, audio, seed=args.seed, **options)[0], audio)
            speed = V.wrist_speed(take).mean(axis=1)
            speech, pause = V.pause_mask(take, len(speed))
            t = (np.arange(len(speed)) + 0.5) / V.EVAL_FPS
            axes[2 * row].plot(t, speed * 100, label=label, lw=1.2, **style)
            axes[2 * row + 1].plot(np.arange(len(take.wrists)) / V.EVAL_FPS, take.wrists[:, 0, 1] * 100,
                                   label=label, lw=1.2, **style)
        for axis in axes[2 * row:2 * row + 2]:
            edges = np.flatnonzero(np.diff(np.concatenate([[0], pause.astype(int), [0]])))
            for begin, end in zip(edges[::2], edges[1::2]):
                axis.axvspan(t[begin], t[min(end, len(t) - 1)], color="C0", alpha=0.12, lw=0)
        axes[2 * row].set_ylabel(f"{kind}\nwrist speed (cm/s)")
        axes[2 * row + 1].set_ylabel(f"{kind}\nright wrist height\nre. hips (cm)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{Path(args.voice).stem}: mean of both wrists, seed {args.seed}; shaded: pauses >= "
                      f"{PAUSE_MIN_S} s (Silero VAD)", fontsize=10)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
