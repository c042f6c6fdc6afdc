"""Figure for docs/VOICES_RHYTHM.md: where the wrist-speed histograms of the generators differ from
the real ZEGGS validation motion, in speech and in pauses separately (the voices evaluation's
definitions: core/evaluation/voices.py), on the unseen voices.

    .venv/bin/python scripts/plot_speed_histograms.py [--voices DIR] [--out docs/evaluation/voices_speed_histograms.png]
"""
import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.evaluation import metrics as M  # noqa: E402
from core.evaluation import voices as V  # noqa: E402
from core.models.generator import load_generator  # noqa: E402
from core.speech.vad import PAUSE_MIN_S  # noqa: E402

EDGES = np.arange(0.0, V.SPEED_MAX + V.SPEED_BIN, V.SPEED_BIN)


def speeds_by_part(takes):
    """(speech, pause) wrist speeds (m/s) pooled over takes; pauses as the evaluation finds them."""
    speech, pause = [], []
    for take in takes:
        speed = V.wrist_speed(take)
        _, in_pause = V.pause_mask(take, len(speed))
        speech.append(speed[~in_pause].ravel())
        pause.append(speed[in_pause].ravel())
    return np.concatenate(speech), np.concatenate(pause)


def histogram(speeds):
    counts, _ = np.histogram(np.minimum(speeds, V.SPEED_MAX - 1e-9), EDGES)
    return counts / max(counts.sum(), 1)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--voices", default=str(V.VOICES_DIR))
    parser.add_argument("--seeds", type=int, default=2, help="takes per clip, seeded as in the evaluation (default 2)")
    parser.add_argument("--out", default="docs/evaluation/voices_speed_histograms.png")
    args = parser.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    reference, _ = V.load_reference(V.DEFAULT_DATA)
    real = speeds_by_part(reference.takes)
    voices = V.load_voices(args.voices)
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    for column, kind in enumerate(("diffusion", "flow")):
        generator = load_generator(kind)
        for label, options, style in (("model alone", dict(pause_calm=0.0, emphasis=0.0), dict(color="0.6", ls=":")),
                                      ("with speech rhythm (default)", {}, dict(color="C3"))):
            per_clip, _ = V.generate_takes(generator, [(n, a, a) for n, a in voices], args.seeds, **options)
            takes = [t for clip in per_clip for t in clip]
            generated = speeds_by_part(takes)
            everything = M.hellinger_distance(V._histogram(takes), reference.histogram)
            for row, part in enumerate(("speech", "pauses")):
                axes[row, column].plot(EDGES[:-1] * 100 + 2.5, histogram(generated[row]), lw=1.5,
                                       label=f"{label} (all: Hellinger {everything:.2f})", **style)
        for row, part in enumerate(("speech", f"pauses >= {PAUSE_MIN_S} s")):
            axis = axes[row, column]
            axis.plot(EDGES[:-1] * 100 + 2.5, histogram(real[row]), color="k", lw=2, label="real, own speech")
            axis.set_title(f"{kind}: {part} (unseen voices, {args.seeds} takes per clip)", fontsize=10)
            axis.set_xlim(0, 200)
            axis.grid(alpha=0.3)
            axis.legend(fontsize=8)
        axes[1, column].set_xlabel("wrist speed (cm/s), 5 cm/s bins")
    axes[0, 0].set_ylabel("share of speech samples")
    axes[1, 0].set_ylabel("share of pause samples")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
