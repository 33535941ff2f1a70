"""Events timed after the run's end: a note each from validate and run, not an error.

A 20 s run of a scenario with a kick at 26 s, or a transition ending at 21 s, was accepted
silently: the kick never acts and the transition is cut short, and nothing said so.
"""

from __future__ import annotations

from conftest import ROOT, cli

SEED = ROOT / "scenarios" / "seed_ch6_ct.toml"  # 50 s; transitions 10-21 s and 31-45 s
REJECTION = ROOT / "scenarios" / "disturbance_rejection.toml"  # 50 s; kicks at 26 s and 47 s


def _notes(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if "the run's end" in ln]


def test_validate_notes_a_kick_and_transitions_after_the_end():
    p = cli("validate", REJECTION, "--set", "duration=20")
    assert p.returncode == 0, p.stderr
    kicks = [ln for ln in _notes(p.stderr) if ".time = " in ln]
    assert kicks and all(ln.startswith("note: disturbances[") and "after the run's end (20 s): it never acts" in ln
                         for ln in kicks), p.stderr
    assert any(".time = 26 s" in ln for ln in kicks) and any(".time = 47 s" in ln for ln in kicks), p.stderr
    p = cli("validate", SEED, "--set", "duration=20")
    assert p.returncode == 0 and p.stdout.startswith("ok: "), p.stderr
    assert _notes(p.stderr) == [
        "note: formation.transitions[0].end = 21 s is after the run's end (20 s): the transition is cut short, "
        "the formation never reaches its 'to'",
        "note: formation.transitions[1].start = 31 s is after the run's end (20 s): it never begins"], p.stderr


def test_no_note_for_events_within_the_run_and_the_run_prints_them_unless_quiet(tmp_path):
    p = cli("validate", SEED)
    assert p.returncode == 0 and _notes(p.stderr) == [], p.stderr
    p = cli("validate", SEED, "--set", "duration=21")  # the first transition ends at the run's end: complete
    assert [ln.split(" = ")[0] for ln in _notes(p.stderr)] == ["note: formation.transitions[1].start"], p.stderr
    args = ("run", SEED, "--set", "duration=1", "--set", "formation.transitions[0].end=30", "--no-rerun", "--no-plot")
    p = cli(*args, "--out", tmp_path)
    assert p.returncode == 0, p.stderr
    assert "note: formation.transitions[0].start = 10 s is after the run's end (1 s): it never begins" \
        in _notes(p.stderr), p.stderr
    q = cli(*args, "--quiet", "--out", tmp_path)
    assert q.returncode == 0 and _notes(q.stderr) == [], q.stderr
