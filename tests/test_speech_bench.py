"""The held-out development protocol: phrasings that build things never measure them."""

from __future__ import annotations

from pipeline.config import load_config
from pipeline.speech.asr import command_grammar
from pipeline.speech.bench import dev_commands, lever_variants
from pipeline.speech.config import speech_config
from pipeline.speech.vocabulary import (
    DEV_TEMPLATES,
    DEV_TEMPLATES_A,
    DEV_TEMPLATES_B,
    TEST_TEMPLATES,
)


def _prefix(template: str) -> str:
    return template.split("{}")[0].strip().lower()


def test_dev_halves_are_disjoint_and_cover_the_dev_phrasings():
    assert not set(DEV_TEMPLATES_A) & set(DEV_TEMPLATES_B)
    assert sorted(DEV_TEMPLATES_A + DEV_TEMPLATES_B) == sorted(DEV_TEMPLATES)
    assert not set(DEV_TEMPLATES) & set(TEST_TEMPLATES)


def test_grammar_of_half_a_knows_no_prefix_of_half_b():
    grammar = command_grammar(DEV_TEMPLATES_A)
    prefixes = grammar.split("<prefix> = ")[1].split(";")[0].split(" | ")
    assert set(prefixes) == {_prefix(t) for t in DEV_TEMPLATES_A} - {""}
    assert not set(prefixes) & {_prefix(t) for t in DEV_TEMPLATES_B}


def test_bench_commands_are_phrased_from_half_b_only():
    cfg = speech_config(load_config("tiny"))
    half_b = {t.split("{}")[0] for t in DEV_TEMPLATES_B}
    for command in dev_commands(cfg, 1):
        assert any(command["text"].startswith(p) for p in half_b), command["text"]
        assert command["voice"] in cfg.dev_voices


def test_every_lever_is_compared_on_and_off_with_the_half_a_grammar():
    variants = lever_variants(speech_config(load_config("tiny")))
    whisper = [c for backend, c in variants.values() if backend == "whisper"]
    assert {(c.denoise, c.second_opinion) for c in whisper} == {
        (d, s) for d in (True, False) for s in ("pocketsphinx", "")
    }
    assert all(c.grammar_phrasings == "dev_a" for _, c in variants.values())


def test_held_out_check_shares_nothing_with_the_corpus_or_the_bench():
    from pipeline.speech.devcheck import CHECK_TEMPLATES, CHECK_VOICES, check_commands

    cfg = speech_config(load_config("default"))
    assert not set(CHECK_TEMPLATES) & (set(DEV_TEMPLATES) | set(TEST_TEMPLATES))
    assert not set(CHECK_VOICES) & (set(cfg.dev_voices) | set(cfg.test_voices))
    commands = check_commands(cfg, 1)
    kinds = {c["kind"] for c in commands}
    assert kinds == {"target", "composed", "non_target"}
    # Negated commands have an answer; a choice between two targets is a refusal.
    for c in commands:
        if c["kind"] == "composed":
            assert (c["target"] == "none") == (" or " in c["text"]), c
    # The other Whisper model is measured at the configured levers.
    names = list(lever_variants(cfg))
    assert any(n.startswith("whisper base") for n in names)
