"""Both shipped generators' whole bodies keep every limit of core.motion.limits.TARGETS on speech
they never heard, over many seeds: elbow, finger joints, wrist speed, hands out of the head, arms
out of the chest (core.motion.measures.violations), with the default settings and with the
rhythm and energy turned up."""
import numpy as np
import pytest

from conftest import shared_path

VOICES = ("de_m_fleurs_de-de_02", "en_f_librispeech_198-209-0000", "en_m_jfk_inaugural1961",
          "es_m_fleurs_es-419_01", "fr_f_fleurs_fr-fr_01", "pt_f_fleurs_pt-br_04")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["diffusion", "flow"])
def test_no_frame_breaks_the_body_on_unseen_voices(kind):
    from core.models.generator import load_generator
    from core.motion.measures import measure, violations
    from core.pipeline.generate import generate_takes
    from core.speech.audio import load_audio

    generator = load_generator(kind)
    broken, frames = {}, 0
    for k, voice in enumerate(VOICES):
        speech = load_audio(shared_path("voices", f"{voice}.wav"))
        settings = [{}] if k % 2 else [{}, {"emphasis": 2.0, "energy": 1.5}]
        for options in settings:
            for take in generate_takes(generator, speech, seed=100 * k, takes=3, **options):
                found = violations(measure(take.body))
                frames += len(found["any"])
                for name, frames_broken in found.items():
                    broken[name] = broken.get(name, 0) + int(frames_broken.sum())
    assert frames > 5000
    assert broken["any"] == 0, broken
