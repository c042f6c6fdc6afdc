"""`python -m core generate --audio IN.wav --out OUT.bvh [...]`: speech -> BVH of gestures.

The pipeline the add-on uses (core.pipeline.generate.generate_takes: the generator's joints and the
whole body), then core.rig.legs (feet planted) -> core.motion.bvh.write_bvh_takes. Takes after the
first go to OUT_take2.bvh, OUT_take3.bvh, ...; take k is the single run with seed + k - 1.
--energy, --keys and --regenerate direct the take (core.pipeline.directing) on the output skeleton. Every
option is checked before the speech is read, and the outputs are replaced together, atomically,
only when every take is complete.
"""
import sys
import time
from pathlib import Path

from .. import validation as check
from ..errors import ArgumentError

# a style reference longer than this is cut (and the cut announced): its codes are fitted to the
# speech anyway, and the flow's forward pass over hours of motion needs GBs
STYLE_MAX_SECONDS = 600.0


def add_arguments(parser):
    parser.add_argument("--audio", required=True, help="speech file: WAV, FLAC, OGG, MP3 or any format libsndfile reads")
    parser.add_argument("--out", required=True, help="output BVH path")
    parser.add_argument("--generator", default="diffusion", choices=("diffusion", "flow"))
    parser.add_argument("--checkpoint", default=None, help="model.safetensors (default: the shipped model)")
    parser.add_argument("--seed", type=check.cli_int(0, check.MAX_SEED), default=0,
                        help=f"same seed, same take (0 to {check.MAX_SEED}; take k uses seed + k - 1)")
    parser.add_argument("--steps", type=check.cli_int(1), default=None,
                        help="denoising steps of the fast sampler (diffusion; default from the checkpoint, "
                             "at most the model's diffusion steps)")
    parser.add_argument("--sampler", default=None, choices=("dpmpp", "ddim", "ddpm"),
                        help="diffusion sampler: dpmpp (DPM-Solver++ 2M, default), ddim, or ddpm "
                             "(the paper's 500-step ancestral sampler; slow)")
    parser.add_argument("--speech-adherence", type=check.cli_float(*check.SPEECH_ADHERENCE_RANGE), default=None,
                        help="diffusion: classifier-free guidance scale, how strongly the motion follows "
                             "the speech (1 = plain model; default from the checkpoint)")
    parser.add_argument("--pause-calm", type=check.cli_float(*check.PAUSE_CALM_RANGE), default=None,
                        help="how still the hands hold through pauses in the speech (0 = as the model "
                             "moves, 1 = a hold; default 1; core/pipeline/rhythm.py)")
    parser.add_argument("--emphasis", type=check.cli_float(*check.EMPHASIS_RANGE), default=None,
                        help="how much more the gestures move on loud, stressed speech than on quiet "
                             "speech (0 = as the model moves; default 1)")
    parser.add_argument("--takes", type=check.cli_int(1, check.MAX_TAKES), default=1,
                        help="number of takes, generated together")
    parser.add_argument("--fps", type=check.cli_float(check.MIN_FPS, check.MAX_FPS), default=None,
                        help="output frame rate (default: the model's)")
    parser.add_argument("--temperature", type=check.cli_float(0.0, check.MAX_TEMPERATURE), default=None,
                        help="noise scale (1 = as trained; default from the checkpoint)")
    parser.add_argument("--style", default=None, help="style reference BVH on any skeleton the retargeter knows (both generators): "
                             "the gestures take on its hand height, speed, range and left/right balance")
    parser.add_argument("--style-strength", type=check.cli_float(*check.STYLE_STRENGTH_RANGE), default=None,
                        help="0 = no style (the plain output) .. 1 = the reference's statistics (default 1; "
                             "needs --style)")
    parser.add_argument("--style-fps", type=check.cli_float(check.MIN_FPS, check.MAX_FPS), default=None,
                        help="frame rate of the style reference, for files whose Frame Time is not a capture rate")
    parser.add_argument("--threads", type=check.cli_int(1, 1024), default=None,
                        help="torch CPU threads (default: core.threads.DEFAULT_THREADS, the fast choice "
                             "on a shared CPU)")
    parser.add_argument("--precision", choices=("auto", "float32", "bfloat16"), default=None,
                        help="the diffusion network's arithmetic (default auto: bfloat16 where the CPU has it "
                             "natively, about 1.7 times as fast; joints then lie about 0.5 mm from float32's take)")
    parser.add_argument("--energy", default=None, metavar="VALUE|CSV",
                        help="gesture amplitude on top of the speech rhythm: a constant (0 to 2; 0.2 a calm "
                             "aside, 1 unchanged, 2 emphatic) or a CSV file of 'time in seconds, energy' rows "
                             "(linear between them)")
    parser.add_argument("--keys", default=None, metavar="POSES.json",
                        help="poses the take passes through: JSON {\"poses\": {frame: {joint: [x, y, z, w]}}}, "
                             "output frames from 0 at --fps, local rotations of the output skeleton's joints")
    parser.add_argument("--regenerate", type=check.cli_int(0), nargs=2, default=None, metavar=("START", "END"),
                        help="sample output frames START to END (inclusive) again with --seed and join them to "
                             "--previous; frames more than 0.25 s outside the range stay as they were")
    parser.add_argument("--previous", default=None, metavar="TAKE.bvh",
                        help="the take to regenerate a range of (a BVH this command wrote for the same speech)")
    parser.add_argument("--upper-body", action="store_true",
                        help="write only the generators' 9 joints (no head, hands or legs)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def take_paths(out, takes):
    out = Path(out)
    return [out] + [out.with_name(f"{out.stem}_take{i}{out.suffix or '.bvh'}") for i in range(2, takes + 1)]


def check_options(args):
    """Options that only make sense together (those a generator lacks: core.pipeline.generate)."""
    check.seed_and_takes(args.seed, args.takes, "--seed", "--takes")
    if args.sampler == "ddpm" and args.steps is not None:
        raise ArgumentError("--steps does not apply to --sampler ddpm (always the model's full "
                            "500-step chain); leave --steps out or choose dpmpp / ddim")
    if (args.regenerate is None) != (args.previous is None):
        raise ArgumentError("--regenerate START END and --previous TAKE.bvh go together: give both or neither")
    if args.regenerate is not None:
        if args.takes != 1:
            raise ArgumentError("--regenerate makes one take: leave --takes out")
        if args.regenerate[1] < args.regenerate[0]:
            raise ArgumentError(f"--regenerate {args.regenerate[0]} {args.regenerate[1]}: END must not come before START")
    if args.style is None:
        for option, value in (("--style-strength", args.style_strength), ("--style-fps", args.style_fps)):
            if value is not None:
                raise ArgumentError(f"{option} needs a --style reference")


def option_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def run(args, generators=None) -> int:
    """generators: a function (kind, checkpoint) -> Generator used instead of loading the model
    (the batch command's workers keep theirs loaded)."""
    from ..speech.audio import SAMPLE_RATE, load_audio, n_frames, over_frames, visible_audio
    from ..models.generator import load_generator
    from ..motion.bvh import read_bvh, write_bvh_takes
    from ..pipeline import generate as pipeline
    from ..rig.legs import FOLLOW_SECONDS, find_legs, plant_feet

    check_options(args)
    audio_path = check.input_file(args.audio, "--audio")
    inputs = [audio_path]
    energy = energy_option(args.energy)
    poses = None
    if args.keys is not None:
        from ..pipeline.directing import read_poses
        poses = read_poses(check.input_file(args.keys, "--keys"))
    for option, value in (("--style", args.style), ("--checkpoint", args.checkpoint), ("--previous", args.previous)):
        if value is not None:
            inputs.append(check.input_file(value, option))
    paths = [check.output_file(p, "--out", inputs=inputs) for p in take_paths(args.out, args.takes)]

    generator = (generators or load_generator)(args.generator, args.checkpoint)
    if hasattr(generator, "precision"):   # set every time: a batch worker reuses its generators
        generator.precision = args.precision or "auto"
    elif args.precision == "bfloat16":
        raise ArgumentError(f"--precision bfloat16 applies to the diffusion generator; the {generator.kind} runs in float32")
    pipeline.sampling_options(generator, option_name, temperature=args.temperature, steps=args.steps,
                              sampler=args.sampler, speech_adherence=args.speech_adherence)
    if args.steps is not None:
        check.steps(args.steps, generator.max_steps, "--steps")
    style = None
    if args.style:
        style = read_bvh(args.style, fps=args.style_fps)
        if style.duration > STYLE_MAX_SECONDS:
            style = style.slice(0, int(STYLE_MAX_SECONDS * style.fps))
            print(f"note: the style reference is longer than {STYLE_MAX_SECONDS:g} s; using its first "
                  f"{STYLE_MAX_SECONDS:g} s", file=sys.stderr)
    fps = args.fps or generator.fps
    audio = over_frames(load_audio(audio_path), fps)
    seconds = len(audio) / SAMPLE_RATE
    previous, window = None, (0, n_frames(len(audio), fps))
    if args.regenerate is not None:   # only the frames the range may change are sampled again
        previous, window = regenerated_window(args, fps, window[1])
        audio = visible_audio(audio, int(round(window[0] / fps * SAMPLE_RATE)),
                              int(round((window[1] - window[0]) / fps * SAMPLE_RATE)))
        energy = energy.later(window[0] / fps) if energy is not None else None
    replaced = [str(p) for p in paths if p.exists()]
    if replaced:
        print(f"note: replacing {len(replaced)} existing file(s) when all {len(paths)} take(s) are done: "
              f"{', '.join(replaced)}", file=sys.stderr)

    def progress(fraction, text):
        if not args.quiet:
            print(f"\r{fraction * 100:5.1f}% {text}   ", end="", file=sys.stderr, flush=True)

    start = time.perf_counter()
    samples = len(audio)
    # hand the pipeline the only reference to the speech, so that it can free it once the features exist
    speech = [audio]
    del audio
    takes = pipeline.generate_takes(generator, speech, seed=args.seed, takes=args.takes,
                                    body=not args.upper_body, progress=progress, threads=args.threads,
                                    style=style, style_strength=1.0 if args.style_strength is None else args.style_strength,
                                    pause_calm=args.pause_calm, emphasis=args.emphasis, temperature=args.temperature,
                                    steps=args.steps, sampler=args.sampler, speech_adherence=args.speech_adherence,
                                    energy=energy)
    if not args.quiet:
        print(file=sys.stderr)
    frames = n_frames(samples, fps)
    whole = []
    for take in takes:
        motion = take.motion if take.body is None else take.body
        if fps != motion.fps:
            motion = motion.resample(fps, frames)
        if take.body is not None:
            # the model's own root translation: the feet follow the hips slowly (core.rig.legs)
            motion = plant_feet(motion, find_legs(motion.skeleton), hips=0, follow_seconds=FOLLOW_SECONDS,
                                in_place=True)
        whole.append(motion)
    whole = directed(args, whole, poses, previous, window[0])
    write_bvh_takes(paths, whole)
    for path, motion in zip(paths, whole):
        print(f"wrote {path} ({motion.num_frames} frames at {fps:g} fps)")
    print(f"{seconds:.1f} s of speech in {time.perf_counter() - start:.1f} s")
    return 0


def energy_option(value):
    """--energy: None, a constant, or a CSV file of time and energy (core.pipeline.directing.Energy)."""
    from ..pipeline.directing import Energy

    if value is None:
        return None
    try:
        number = float(value)
    except ValueError:
        return Energy.read_csv(check.input_file(value, "--energy"))
    try:
        return Energy.constant(number)
    except ArgumentError as error:
        raise ArgumentError(f"--energy {value}: {error}") from None


def regenerated_window(args, fps: float, frames: int) -> tuple:
    """(the --previous take, the frames (first, stop) of it that --regenerate samples again)."""
    from ..motion.bvh import read_bvh
    from ..pipeline import directing

    previous = read_bvh(args.previous)
    if abs(previous.fps - fps) > 1e-3 * fps:
        raise ArgumentError(f"--previous {args.previous} is at {previous.fps:g} fps and this take at {fps:g}: "
                            f"give --fps {previous.fps:g}")
    start, last = args.regenerate
    if last >= previous.num_frames:
        raise ArgumentError(f"--regenerate {start} {last}: the previous take has frames 0 to {previous.num_frames - 1}")
    if previous.num_frames != frames:
        raise ArgumentError(f"the previous take has {previous.num_frames} frames and the speech gives {frames}: "
                            "give the take made from this speech at this frame rate")
    return previous, directing.sampled_window(frames, *directing.join_window(frames, start, last + 1, fps), fps)


def directed(args, takes, poses, previous=None, offset=0):
    """The takes after --keys and --regenerate (core.pipeline.directing), on the output skeleton:
    with --regenerate, takes[0] is the sample of `previous`' frames from `offset` on."""
    from ..pipeline import directing

    keys = directing.motion_keys(takes[0] if previous is None else previous, poses) if poses else {}
    if args.regenerate is None:
        return [directing.follow_motion_keys(take, keys) for take in takes]
    start, last = args.regenerate
    return [directing.join_motion(previous, takes[0], start, last + 1, keys, offset=offset)]
