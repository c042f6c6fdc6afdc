"""`python -m core train --generator diffusion|flow --data DIR --out DIR ...`

Loads the dataset once, asks the generator's training module (core.training.diffusion /
core.training.flow) for its model and windows, and runs the shared loop (core.training.fit).
Each training module provides

    add_training_arguments(parser)                    its own options (prefixed with its kind)
    build_<kind>_for_training(args, dataset) -> (model, train_windows, val_windows, checkpoint_config)

Launch under `torchrun --nproc_per_node=P -m core train ...` for DistributedDataParallel.
Re-running the same command with the same --out resumes from `--out/resume.safetensors`.
"""
import shlex
import sys
from pathlib import Path

from .. import validation as check
from ..errors import ArgumentError, DatasetError

GENERATORS = ("diffusion", "flow")


def _training_modules() -> dict:
    from ..training import diffusion, flow

    return {"diffusion": (diffusion, diffusion.build_diffusion_for_training),
            "flow": (flow, flow.build_flow_for_training)}


def add_arguments(parser):
    parser.add_argument("--generator", choices=GENERATORS, default="diffusion")
    parser.add_argument("--data", required=True, help="dataset folder (e.g. ../shared/data)")
    parser.add_argument("--out", required=True, help="output folder: model.safetensors, train_log.csv, resume state")
    parser.add_argument("--fps", type=check.cli_float(check.MIN_FPS, check.MAX_FPS), default=20.0, help="model frame rate")
    parser.add_argument("--root-encoding", choices=("offset", "velocity"), default="velocity",
                        help="hips x/z as offsets from where the speaker stands (no drift) or as "
                             "velocities (integrated when decoding; the older checkpoints)")
    parser.add_argument("--exclude-takes", nargs="+", default=(), metavar="TAKE",
                        help="leave these takes out of training and validation (names without _mirror, "
                             "e.g. 067_Speech_2), with their mirrors and augmented copies")
    speech = parser.add_argument_group("speech features and augmentation (core.speech.features, core.speech.augment)")
    speech.add_argument("--vad", action="store_true", help="add the Silero speech probability")
    speech.add_argument("--prosody", action="store_true",
                        help="add per-utterance prosody (relative energy, F0 z, voicing, onsets, rate)")
    speech.add_argument("--utterance-normalise", action="store_true",
                        help="normalise the log-mel part per utterance (mean/variance over its speech)")
    speech.add_argument("--mels", type=check.cli_int(1, 256), default=64,
                        help="log-mel bands (fewer: a coarser spectrum, less of who is speaking)")
    speech.add_argument("--augment-copies", type=check.cli_int(0, 20), default=0,
                        help="transformed copies of every training clip (pitch, formants, EQ, reverb, noise, gain)")
    speech.add_argument("--time-stretch", type=check.cli_float(0.0, 0.5), default=0.1,
                        help="augmented copies: speech and motion stretched together by up to this fraction")
    speech.add_argument("--shorten-pauses", type=check.cli_float(0.0, 10.0), default=0.0, metavar="SECONDS",
                        help="also train on every clip with its pauses cut to at most this long, speech and "
                             "motion together (long unbroken speech, as in read speech; needs --vad; 0: off)")
    loop = parser.add_argument_group("training loop (core.training.TrainConfig)")
    loop.add_argument("--steps", type=check.cli_int(1), default=5000)
    loop.add_argument("--batch-size", type=check.cli_int(1), default=32, help="per process")
    loop.add_argument("--lr", type=check.cli_float(0.0, 10.0, minimum_inclusive=False), default=2e-4)
    loop.add_argument("--weight-decay", type=check.cli_float(0.0, 10.0), default=0.0)
    loop.add_argument("--warmup-steps", type=check.cli_int(0), default=500)
    loop.add_argument("--grad-clip", type=check.cli_float(0.0), default=1.0)
    loop.add_argument("--ema-decay", type=check.cli_float(0.0, 0.99999), default=0.999, help="0 ships the raw weights")
    loop.add_argument("--log-every", type=check.cli_int(1), default=50)
    loop.add_argument("--val-every", type=check.cli_int(1), default=250)
    loop.add_argument("--checkpoint-every", type=check.cli_int(1), default=500, help="steps")
    loop.add_argument("--checkpoint-minutes", type=check.cli_float(0.0, minimum_inclusive=False), default=5.0)
    loop.add_argument("--max-minutes", type=check.cli_float(0.0, minimum_inclusive=False), default=None, help="stop and save after this long")
    loop.add_argument("--seed", type=check.cli_int(0, check.MAX_SEED), default=0)
    loop.add_argument("--threads", type=check.cli_int(1, 1024), default=None, help="torch CPU threads")
    loop.add_argument("--device", default=None, help="cpu / cuda (default: cuda when available)")
    for kind, (module, _build) in _training_modules().items():
        module.add_training_arguments(parser.add_argument_group(f"{kind} model"))


def run(args) -> int:
    from ..training.dataset import augmented_clips, load_dataset, pause_shortened_clips
    from ..speech.features import FeatureConfig
    from ..training import TrainConfig, fit

    import torch

    data = Path(args.data)
    if not data.is_dir():
        raise DatasetError(f"dataset folder not found: {data}. Pass --data pointing at a folder of "
                           "takes (e.g. ../shared/data).")
    check.output_folder(args.out, "--out", inputs=[data])
    if args.shorten_pauses > 0 and not args.vad:
        raise ArgumentError("--shorten-pauses finds the pauses with the voice activity feature: add --vad")
    if args.generator == "diffusion":
        if args.diffusion_hidden % args.diffusion_heads:
            raise ArgumentError(f"--diffusion-hidden {args.diffusion_hidden} must be a multiple of "
                                f"--diffusion-heads {args.diffusion_heads}")
        if args.diffusion_context % 2 == 0:
            raise ArgumentError(f"--diffusion-context must be odd (a kernel centred on its frame), "
                                f"got {args.diffusion_context}")
    if args.threads:
        torch.set_num_threads(args.threads)
    _module, builder = _training_modules()[args.generator]
    features = FeatureConfig(vad=args.vad, prosody=args.prosody, utterance_normalise=args.utterance_normalise,
                             n_mels=args.mels)
    dataset = load_dataset(data, fps=args.fps, features=features, exclude_groups=args.exclude_takes)
    originals = list(dataset.train)
    if args.augment_copies > 0:
        print(f"augmenting: {args.augment_copies} copies of {len(dataset.train)} training clips", flush=True)
        dataset.train = dataset.train + augmented_clips(dataset.train, features, args.augment_copies,
                                                        args.time_stretch, args.seed,
                                                        log=lambda line: print(line, flush=True))
    if args.shorten_pauses > 0:
        print(f"shortening pauses to {args.shorten_pauses:g} s in {len(originals)} training clips", flush=True)
        dataset.train = dataset.train + pause_shortened_clips(originals, features, args.shorten_pauses,
                                                              log=lambda line: print(line, flush=True))
    torch.manual_seed(args.seed)
    model, train_windows, val_windows, checkpoint_config = builder(args, dataset)
    checkpoint_config = dict(checkpoint_config)
    checkpoint_config.setdefault("command", "python -m core " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
    config = TrainConfig(
        steps=args.steps, batch_size=args.batch_size, lr=args.lr, weight_decay=args.weight_decay,
        warmup_steps=args.warmup_steps, grad_clip=args.grad_clip, ema_decay=args.ema_decay or None,
        log_every=args.log_every, val_every=args.val_every, checkpoint_every=args.checkpoint_every,
        checkpoint_every_minutes=args.checkpoint_minutes, max_minutes=args.max_minutes, seed=args.seed,
        num_threads=args.threads, device=args.device)
    result = fit(model, train_windows, val_windows, config, args.out, checkpoint_config,
                 log=lambda line: print(line, flush=True))
    val = "n/a" if result.val_loss is None else f"{result.val_loss:.4f}"
    print(f"done: {result.steps} steps, {result.samples_seen} windows seen, {result.seconds / 60:.1f} min, "
          f"val loss {val} -> {result.model_path}", flush=True)
    return 0
