"""The one generation pipeline, for every caller: the command line, the add-on's job (and so the
batch entry) and the evaluation.

    speech features -> sample (the generator's network) -> gesture gain -> style correction
    -> smoothing -> speech rhythm (strokes up to human wrist speeds) -> decode -> settled root
    -> the body's guards (core.rig.guard: elbows, wrists, arms out of the torso and head)
                                                                      generate(): the 9 joints
    -> neck, head, clavicles and fingers from the body model
    -> the arms kept out of the whole body's own head and torso   generate_takes(): the whole body

One seed rule for everything random: take k of a run with seed S is the run with seed S + k - 1
and one take, the generator's noise and the body model's draws alike.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .. import validation as check
from ..errors import ArgumentError
from ..rig.guard import guarded, keep_arms_clear
from . import directing, shaping
from .rhythm import rhythm_map

# the options of a generator's sampling; each generator names those it takes (sampling_options)
SAMPLING_OPTIONS = ("temperature", "steps", "sampler", "speech_adherence")


def take_seeds(seed: int, takes: int) -> list:
    return [int(seed) + k for k in range(int(takes))]


def sampling_options(generator, spell=lambda name: name, **options) -> dict:
    """The sampling options given (not None), refused with a clear error where `generator` has no
    such option; spell(name) is how the caller writes it ("--steps")."""
    given = {name: value for name, value in options.items() if value is not None}
    for name in given:
        if name not in generator.sampling_options:
            takes = ", ".join(spell(n) for n in generator.sampling_options) or "none"
            raise ArgumentError(f"{spell(name)} does not apply to the {generator.kind} generator "
                                f"(it takes {takes}); leave {spell(name)} out")
    return given


def handed_over(speech):
    """The speech array; `[array]` is emptied, so that a caller can hand over its only reference
    (0.7 GB at the 3-hour limit) and the pipeline free it before sampling, whatever the call (one
    with many keywords or **options keeps its positional arguments alive until it returns)."""
    return speech.pop() if isinstance(speech, list) else speech


def generate(generator, audio16k, *, seed=0, takes=1, temperature=None, steps=None, sampler=None,
             speech_adherence=None, pause_calm=None, emphasis=None, style=None, style_strength=1.0,
             style_guidance=True, smoothing_frames=None, threads=None, progress=None, should_cancel=None,
             style_report=None, energy=None) -> list:
    """The generator's joints for every take: a Motion on its skeleton at its rate, exactly
    n_frames(len(audio16k), generator.fps) long; the same seed gives the same bits. audio16k: float32
    mono at 16 kHz, or a one-element list of it (handed_over).

    style: a reference Motion on any skeleton core.rig.retarget knows; the plain take is
    corrected toward its statistics (core.pipeline.style_guidance), or, with style_guidance
    False, the reference's latent codes are sampled (the flow paper's style transfer).
    style_report: a dict that a styled run fills with the plain takes' statistics ("plain").
    pause_calm, emphasis: the speech rhythm (core.pipeline.rhythm; None = the checkpoint's).
    energy: gesture amplitude over time on top of the rhythm (core.pipeline.directing.Energy or a
    number; None or 1 everywhere = the take unchanged, bit for bit).
    threads: torch threads (None: core.threads' default). Errors users can cause raise
    core.errors.GestureError; should_cancel() returning True raises core.errors.Cancelled."""
    import torch

    from ..threads import torch_threads

    sampling = sampling_options(generator, temperature=temperature, steps=steps, sampler=sampler,
                                speech_adherence=speech_adherence)
    audio16k, options = check.generation_options(
        handed_over(audio16k), generator.max_steps, seed=seed, takes=takes, style_strength=style_strength, threads=threads,
        pause_calm=pause_calm, emphasis=emphasis, **sampling)
    sampling.update({name: options[name] for name in sampling}, seed=options["seed"], takes=options["takes"],
                    progress=progress, should_cancel=should_cancel)
    strength = options["style_strength"] if style is not None else 0.0
    energy = directing.energy_curve(energy)   # refused before the long work when out of range
    sigma = generator.output_smoothing(sampler) if smoothing_frames is None else float(smoothing_frames)
    with torch_threads(options["threads"]), torch.inference_mode():
        features = generator.speech_features(audio16k)
        frames = generator.frames(features)
        rhythm = rhythm_map(generator, audio16k, frames, options["pause_calm"],
                            options["emphasis"], features=generator.rhythm_features(features))
        # the energy acts on the output only: the style correction measures the rhythm's take
        shaped = directing.with_energy(rhythm, directing.energy_gain(energy, frames, generator.fps))
        # a caller that handed over its only reference (the CLI does) gets the speech's memory back
        # before sampling: 0.7 GB for the 3-hour limit
        del audio16k
        if style is not None and not style_guidance:
            poses = generator.sample(features, style=style, style_strength=strength, **sampling)
        else:
            poses = generator.sample(features, **sampling)
        poses = shaping.gesture_gain(generator, poses)

        def finish(poses):
            return [guarded(shaping.rhythm_motion(generator, p, shaped))
                    for p in shaping.smooth(poses, sigma, generator.smoothed_channels())]

        if strength > 0 and style_guidance:
            from .style_guidance import report_plain, styled

            plain = poses
            poses = styled(generator, plain.clone(), rhythm, style, strength)
            report_plain(style_report, finish, plain)
        motions = finish(poses)
    if progress is not None:
        progress(1.0, "done")
    return motions


@dataclass
class Take:
    seed: int        # the seed that makes this take alone
    motion: object   # core Motion: the generator's joints (its skeleton and rate)
    body: object     # core Motion of the whole body (core.rig.body's skeleton and rate), or None


_body_models = {}   # {file identity: core.rig.body.BodyModel}, the last loaded


def body_model(path=None):
    """The whole-body model, loaded once and again only when its file changes."""
    from ..rig.body import DEFAULT_MODEL, BodyModel

    path = Path(path or DEFAULT_MODEL)
    key = (str(path), *((path.stat().st_size, path.stat().st_mtime_ns) if path.is_file() else ()))
    if key not in _body_models:
        _body_models.clear()
        _body_models[key] = BodyModel.load(path)
    return _body_models[key]


def whole_body(motion, seed: int, *, audio16k=None, level=None, joints=None):
    """The generator's take with neck, head, clavicles and fingers around it (core.rig.body) at
    the body model's rate, drawn with the take's seed; the head follows the speech's loudness
    (`audio16k`, or its per-frame `level`). joints: the names a rig maps (no other finger joints
    are computed). A motion without the generators' 9 joints passes unchanged."""
    from ..motion.joints import UPPER9_NAMES

    if not set(UPPER9_NAMES) <= set(motion.skeleton.names):
        return motion
    model = body_model()
    if abs(motion.fps - model.fps) > 1e-9:
        motion = motion.resample(model.fps, None if level is None else len(level))
    # the body model moves the head and the shoulders and adds the fingers: check the arms again
    return keep_arms_clear(model.whole_body(motion, audio16k, seed=seed, level=level, joints=joints))


def generate_takes(generator, audio16k, *, seed=0, takes=1, body=True, joints=None, temperature=None, steps=None,
                   sampler=None, speech_adherence=None, pause_calm=None, emphasis=None, style=None,
                   style_strength=1.0, threads=None, progress=None, should_cancel=None, style_report=None,
                   energy=None) -> list:
    """Every take of generate() (the same options), each with its whole body (body=True) drawn
    with the take's own seed: [Take]. joints: the names a rig maps (see whole_body)."""
    from ..rig.body import loudness
    from ..speech.audio import n_frames

    # the only reference after this line when the caller passed a temporary
    speech = [check.audio_array(handed_over(audio16k), "the speech array")]
    del audio16k
    level = None
    if body:   # the head's loudness, measured now so that the speech can go before sampling
        fps = body_model().fps
        level = loudness(speech[0], n_frames(len(speech[0]), fps), fps)
    motions = generate(generator, speech, seed=seed, takes=takes, temperature=temperature, steps=steps,
                       sampler=sampler, speech_adherence=speech_adherence, pause_calm=pause_calm,
                       emphasis=emphasis, style=style, style_strength=style_strength, threads=threads,
                       progress=progress, should_cancel=should_cancel, style_report=style_report, energy=energy)
    return [Take(s, m, whole_body(m, s, level=level, joints=joints) if body else None)
            for s, m in zip(take_seeds(seed, len(motions)), motions)]
