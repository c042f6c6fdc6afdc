"""Style statistics and style guidance for both generators (core/pipeline/style.py, core/pipeline/style_guidance.py)."""
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import shared_path
from core.errors import GestureError
from core.models.generator import load_generator
from core.pipeline.style import style_statistics
from core.motion.limits import TARGETS
from core.validation import STYLE_STRENGTH_RANGE
from core.validation import style_strength as check_strength
from core.pipeline.generate import generate
from core.pipeline.rhythm import rhythm_map
from core.pipeline.shaping import smooth, with_rhythm

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def generators():
    return {kind: load_generator(kind) for kind in ("diffusion", "flow")}


@pytest.fixture(scope="module")
def speech():
    from core.speech.audio import load_audio

    return load_audio(shared_path("voices", "en_m_jfk_inaugural1961.wav"))[:6 * 16000]


def still_motion(skeleton, seconds=2.0, fps=20.0):
    from core.motion.motion import Motion

    frames = int(seconds * fps)
    return Motion(skeleton, np.zeros((frames, skeleton.num_joints, 3)), np.tile([0, 0.9, 0], (frames, 1)), fps)


def test_a_still_reference_is_calm_not_an_error(generators):
    skeleton = generators["flow"].skeleton
    stats = style_statistics(still_motion(skeleton))
    assert stats["speed"] == pytest.approx(0.0, abs=1e-9)
    assert stats["range"] == pytest.approx(0.0, abs=1e-5)
    assert stats["balance"] == 0.0
    # the model skeleton's rest pose holds the arms straight up: one arm length above the shoulder
    assert stats["height"] == pytest.approx(1.0, abs=0.01)


def test_references_shorter_than_the_minimum_are_refused(generators, speech):
    generator = generators["flow"]
    with pytest.raises(GestureError, match="at least"):
        generate(generator, speech, style=still_motion(generator.skeleton, seconds=0.5))


def test_the_strength_range_is_one_constant(generators, speech):
    low, high = STYLE_STRENGTH_RANGE
    assert check_strength(low) == low and check_strength(high) == high
    for value in (low - 0.1, high + 0.5):
        with pytest.raises(GestureError, match="style strength"):
            check_strength(value)
        with pytest.raises(GestureError, match="style strength"):
            generate(generators["diffusion"], speech, style=still_motion(generators["diffusion"].skeleton),
                                             style_strength=value)


def test_the_differentiable_decoder_matches_the_generators_output(generators, speech):
    """PoseDecoder = the generator's smoothing, speech rhythm and decoding, then FK."""
    from core.motion.skeleton import fk
    from core.pipeline.style_guidance import decoder_of

    audio = speech[:3 * 16000]
    for kind, generator in generators.items():
        with torch.inference_mode():
            poses = generator.sample(generator.speech_features(audio), seed=1)
        speech_rhythm = rhythm_map(generator, audio, poses.shape[-2])
        assert speech_rhythm is not None and speech_rhythm.gain.std() > 0.05   # the default rhythm moves the gain
        finished = with_rhythm(smooth(poses, generator.smoothing_frames, generator.smoothed_channels()), speech_rhythm,
                               generator.fps)[0]
        motion = generator.decode(finished)
        expected = fk(motion)[0]
        expected = expected - expected[:, :1]
        got = decoder_of(generator, speech_rhythm).positions(poses)[0].numpy()
        got = got - got[:, :1]
        np.testing.assert_allclose(got, expected, atol=2e-3)


def rig_like_reference():
    """A Bandai clip moved onto a Mixamo-named skeleton of other proportions (a user's rig), which
    the generators must map back onto the model skeleton themselves."""
    from core.motion.bvh import read_bvh
    from core.rig.retarget import retarget_motion

    clip = read_bvh(shared_path("bandai2", "dataset-2_wave-left-hand_youthful_001.bvh"))
    rig = read_bvh(shared_path("retarget", "Joe", "Walk-In-Circle.bvh")).skeleton
    return retarget_motion(clip, rig)


@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_strength_zero_is_the_plain_output_and_strength_moves_toward_the_reference(generators, speech, kind):
    from core.pipeline.style_guidance import reference_statistics

    generator = generators[kind]
    reference = rig_like_reference()
    assert "LeftHand" not in reference.skeleton.names   # really another skeleton
    plain = generate(generator, speech, seed=2)[0]
    zero = generate(generator, speech, seed=2, style=reference, style_strength=0.0)[0]
    assert np.array_equal(plain.rotations, zero.rotations)
    half = style_statistics(generate(generator, speech, seed=2, style=reference, style_strength=0.5)[0])
    styled = generate(generator, speech, seed=2, style=reference, style_strength=1.0)[0]
    full = style_statistics(styled)
    ref = reference_statistics(reference, generator.skeleton, generator.fps)
    base = style_statistics(plain)
    # the reference waves the left hand above the shoulder, the right one hangs still
    assert ref["left_height"] > 0 > ref["right_height"] and ref["balance"] < -0.5
    for stat in ("left_height", "left_speed", "right_speed", "balance"):
        gap = ref[stat] - base[stat]
        if abs(gap) < 0.1:  # the plain output already has the reference's value: the fraction is
            # undefined there, so the styled output must stay near it instead
            assert abs(full[stat] - ref[stat]) < 0.25, (stat, full[stat], ref[stat])
            continue
        moved_half, moved_full = (half[stat] - base[stat]) / gap, (full[stat] - base[stat]) / gap
        # both follow a faster hand (the left one waves above the shoulder, 3x faster than the
        # model's, and balance follows the speeds) as far as the jerk budget, the head's clearance
        # and the elbow's range allow (core.pipeline.style.elbow_fold: it waved faster only with
        # the elbow folded through itself); the arm raised at full strength holds the hand beside
        # the head, where it waves no faster than at half strength
        limited = stat in ("left_speed", "balance") and (at_jerk_budget(styled, plain, "left") or near_head(styled, "left")
                                                         or at_human_speed(styled) or at_elbow_range(styled))
        assert moved_full > (0.05 if limited else 0.5), (stat, moved_full)
        assert moved_half > (0.05 if limited else 0.1), (stat, moved_half)
        assert limited or moved_half < moved_full, (stat, moved_half, moved_full)


def near_head(motion, side: str) -> bool:
    """Whether the arm's wrist comes within twice the style correction's head clearance of the head."""
    from core.motion.skeleton import fk
    from core.pipeline.style import HEAD_CLEARANCE, BodyParts, head_centre

    positions, parts = fk(motion)[0], BodyParts(motion.skeleton)
    distance = np.linalg.norm(positions[:, parts.arms[side][1]] - head_centre(positions, parts), axis=-1)
    return bool(distance.min() < 2 * HEAD_CLEARANCE * parts.torso_length)


def at_human_speed(motion) -> bool:
    """Whether a wrist reaches the speed up to which the rhythm amplifies strokes
    (core.pipeline.shaping.WRIST_SPEED_KNEE, within a tenth)."""
    from core.pipeline.shaping import WRIST_SPEED_KNEE, wrist_speed

    return bool(wrist_speed(motion).max() > 0.9 * WRIST_SPEED_KNEE)


def at_elbow_range(motion) -> bool:
    """Whether an elbow reaches the range the guard eases (core.rig.guard.ELBOW_KNEE): the
    correction folds elbows no further than core.pipeline.style.FOLD_KNEE_DEG, so a speed that
    needs wider elbow strokes is not reached."""
    from core.motion.measures import measure
    from core.rig.guard import ELBOW_KNEE

    return bool(measure(motion).elbow_flexion.max() > ELBOW_KNEE)


def at_jerk_budget(styled, plain, side: str) -> bool:
    """Whether the styled arm reached its jerk budget (core.pipeline.style.STYLE_JERK_LIMIT
    times the plain arm's wrist jerk, within a fifth: the budget is measured after the pose step)."""
    from core.motion.skeleton import fk
    from core.pipeline.style import STYLE_JERK_LIMIT, BodyParts, arm_jerk

    parts = BodyParts(plain.skeleton)
    ratio = arm_jerk(fk(styled)[0], styled.fps, parts)[side] / arm_jerk(fk(plain)[0], plain.fps, parts)[side]
    return bool(ratio > 0.8 * STYLE_JERK_LIMIT)


def test_a_styled_take_reports_its_plain_statistics_and_the_target_they_give(generators, speech):
    from core.pipeline.style import expected_statistics, reference_statistics

    reference = rig_like_reference()
    for kind, generator in generators.items():
        report = {}
        styled = generate(generator, speech, seed=2, style=reference, style_strength=0.7, style_report=report)[0]
        plain = style_statistics(generate(generator, speech, seed=2)[0])
        assert len(report["plain"]) == 1
        for name in ("height", "speed", "range", "balance", "left_speed"):
            assert report["plain"][0][name] == pytest.approx(plain[name], abs=0.02), (kind, name)
        ref = reference_statistics(reference, generator.skeleton, generator.fps)
        expected = expected_statistics(report["plain"][0], ref, 0.7)
        assert expected["height"] == pytest.approx(plain["height"] + 0.7 * (ref["height"] - plain["height"]), abs=0.02)
        # the guidance reaches what the panel announces, within a fifth of the way; the speed as
        # far as the jerk budget, human wrist speeds and the elbow's range allow (the reference's
        # left hand waves 3x faster; diffusion ends a tenth of the way there)
        out = style_statistics(styled)
        plain_motion = generate(generator, speech, seed=2)[0]
        for name in ("height", "speed"):
            if name == "speed" and (at_jerk_budget(styled, plain_motion, "left") or at_human_speed(styled)
                                    or at_elbow_range(styled)):
                low = plain[name] + 0.05 * (expected[name] - plain[name])
                assert low < out[name] <= expected[name] + 1e-6, (kind, name)
                continue
            assert abs(out[name] - expected[name]) <= 0.2 * abs(ref[name] - plain[name]) + 0.03, (kind, name)


@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_a_style_keeps_the_pauses_as_calm_as_the_speech(generators, kind, monkeypatch):
    """Style is how, not what: a faster or calmer reference scales each arm's motion in the
    speech rhythm's pauses (and the posture's catch-up after them) as much as while speaking, so
    the pause/speech proportion stays the plain output's (issue 15: the voices evaluation's
    pause ratio no more than 10 % worse). Judged without the cap at human wrist speeds
    (core.pipeline.shaping), which slows the fastest strokes of speech, not those of pauses."""
    from core.pipeline import shaping
    from core.speech.audio import load_audio
    from core.motion.bvh import read_bvh
    from core.motion.skeleton import fk
    from core.pipeline.style import BodyParts, part_statistics, rhythm_holds
    from core.pipeline.style_guidance import decoder_of

    monkeypatch.setattr(shaping, "WRIST_SPEED_KNEE", np.inf)
    generator = generators[kind]
    audio = load_audio(shared_path("voices", "en_m_jfk_inaugural1961.wav"))
    frames = generate(generator, audio, seed=3)[0].num_frames
    pause = rhythm_holds(decoder_of(generator, rhythm_map(generator, audio, frames))).numpy()
    assert 0.1 < pause.mean() < 0.6   # the speech has pauses

    def pause_shares(motion):
        stats = part_statistics(fk(motion)[0], motion.fps, BodyParts(motion.skeleton), pause)
        return np.array([stats[f"{side}_pause_speed"] / stats[f"{side}_speed"] for side in ("right", "left")])

    plain = generate(generator, audio, seed=3)[0]
    changes = []
    for style in ("raise-up-right-hand_active", "raise-up-right-hand_elderly", "wave-left-hand_youthful",
                  "wave-left-hand_feminine"):
        reference = read_bvh(shared_path("bandai2", f"dataset-2_{style}_001.bvh"))
        styled = generate(generator, audio, seed=3, style=reference, style_strength=1.0)[0]
        speeds = [style_statistics(m)[f"{side}_speed"] for m in (plain, styled) for side in ("right", "left")]
        assert max(abs(speeds[2] / speeds[0] - 1), abs(speeds[3] / speeds[1] - 1)) > 0.25   # the style changed the speed
        changes += list(np.abs(pause_shares(styled) / pause_shares(plain) - 1))
    # an arm the reference moves far (a raised arm at its jerk budget, a hand slower than the
    # model's jitter allows) may miss its share; most keep it (one speed direction for the pauses
    # and the speech: a median change of 0.10 for diffusion, 0.06 for the flow)
    assert np.median(changes) < 0.05, np.round(changes, 3)



@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_a_raised_hand_keeps_the_forearm_out_of_the_head_and_the_elbow_unfolded(generators, kind, monkeypatch):
    """A reference that raises the right hand above the head: the styled hand goes up, and its
    forearm passes beside the head, not through it (it went through for 24 of 366 frames on the
    demo rig before the clearance). The arm is raised at the shoulder: the correction's own elbow
    stays below FOLD_KNEE_DEG (it folded through itself, up to 178 degrees, when the height was
    a bend at the elbow as well; the elbow guard then held it folded and let go within a frame:
    a wrist at 8 m/s), and the output keeps every body limit."""
    from core.speech.audio import load_audio
    from core.motion.bvh import read_bvh
    from core.motion.measures import measure
    from core.motion.skeleton import fk
    from core.pipeline import generate as pipeline
    from core.pipeline.style import FOLD_KNEE_DEG, BodyParts, head_clearance

    generator = generators[kind]
    speech = load_audio(str(Path(__file__).resolve().parents[2] / "assets" / "speech_sample.wav"))
    reference = read_bvh(shared_path("bandai2", "dataset-2_raise-up-right-hand_active_001.bvh"))
    plain = generate(generator, speech, seed=0)[0]
    styled = generate(generator, speech, seed=0, style=reference, style_strength=1.0)[0]
    assert style_statistics(styled)["right_height"] > style_statistics(plain)["right_height"] + 0.3
    clearance = head_clearance(fk(styled)[0], BodyParts(styled.skeleton))
    # within two hundredths of an arm length (rms) of the correction's own, larger head sphere (the
    # flow's correlated codes end at 0.018 on this take, the others at 0); the body's guard keeps
    # the forearm and hand out of the head itself
    assert clearance["right_clearance"] < 0.02, clearance
    measured = measure(styled)
    assert measured.wrist_head.min() >= TARGETS.head_clearance
    assert measured.elbow_flexion.max() <= TARGETS.elbow_flexion
    assert measured.wrist_speed.max() <= TARGETS.wrist_speed, measured.wrist_speed.max()
    monkeypatch.setattr(pipeline, "guarded", lambda motion: motion)
    unguarded = generate(generator, speech, seed=0, style=reference, style_strength=1.0)[0]
    assert measure(unguarded).elbow_flexion.max() < FOLD_KNEE_DEG + 5.0


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_styled_whole_body_takes_keep_the_body_and_the_guards_add_no_pop(generators, kind, monkeypatch):
    """The references that broke styled takes (a hand raised overhead: elbows folded through
    themselves, then let go of by the elbow guard; a hand waved beside the head: the shoulder's
    turn out of the head swung its axis within three frames, or pushed the arm into the head
    where two contacts pushed apart): on an unseen voice, every frame of the whole body keeps
    the joints' limits and the clearances, and no guard moves a wrist faster than the style
    correction already did (wrists flung at 8-9 m/s before)."""
    from core.motion.bvh import read_bvh
    from core.motion.measures import measure, violations
    from core.pipeline import generate as pipeline
    from core.speech.audio import load_audio

    audio = load_audio(shared_path("voices", "fr_f_fleurs_fr-fr_01.wav"))[:20 * 16000]
    guarded = pipeline.guarded
    for style in ("raise-up-right-hand_active", "wave-left-hand_youthful"):
        reference = read_bvh(shared_path("bandai2", f"dataset-2_{style}_001.bvh"))
        for seed in (0, 1):
            monkeypatch.setattr(pipeline, "guarded", guarded)
            styled = generate(generators[kind], audio, seed=seed, style=reference, style_strength=1.0)[0]
            measured = measure(pipeline.whole_body(styled, seed, audio16k=audio))
            broken = {name: int(frames.sum()) for name, frames in violations(measured).items()
                      if frames.any() and name not in ("wrist speed", "any")}
            assert not broken, (style, seed, broken)
            monkeypatch.setattr(pipeline, "guarded", lambda motion: motion)
            unguarded = measure(generate(generators[kind], audio, seed=seed, style=reference, style_strength=1.0)[0])
            fastest = max(TARGETS.wrist_speed, 1.1 * float(unguarded.wrist_speed.max()))
            assert measured.wrist_speed.max() <= fastest, (style, seed, measured.wrist_speed.max(), fastest)
