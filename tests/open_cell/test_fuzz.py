"""Fuzzed input (tests/helpers/fuzzing.py): 200 generated scenes and command lines, fixed and derandomized.

Every example runs to completion on a tiny mesh over a short time, or exits 2 with one
`fem: error:` line; never a traceback, a hang, a write outside --out, or a NaN in a finished
run.  `demos/fuzz_report.py` runs 5000 examples and writes what it finds; each finding becomes a
fixed case in tests/test_cli.py.
"""
from __future__ import annotations

import itertools

import pytest
from hypothesis import HealthCheck, Phase, find, given, settings

import fuzzing

_count = itertools.count()


def test_the_fuzzer_makes_valid_and_invalid_examples(tmp_path):
    """The generator reaches both outcomes (so the property below tests runs, not just refusals):
    among its first 40 examples there is one that runs (exit 0) and one that is refused (exit 2)."""
    for code in (0, 2):
        found = find(fuzzing.examples(), lambda ex, code=code: fuzzing.run_example(
                         ex, tmp_path / f"e{next(_count)}").code == code,
                     settings=settings(max_examples=40, derandomize=True, database=None, deadline=None, phases=[Phase.generate],
                                       suppress_health_check=list(HealthCheck)))
        assert isinstance(found, fuzzing.Example)


def _check(ex) -> None:
    outcome = fuzzing.run_in_temporary_folder(ex)
    assert outcome.ok, (f"{outcome.why}\nargv: {outcome.argv}\nscene:\n{outcome.scene}\n"
                        f"stderr:\n{outcome.stderr[-2000:]}")


@pytest.mark.slow
@settings(max_examples=200, derandomize=True, database=None, deadline=None, suppress_health_check=list(HealthCheck))
@given(fuzzing.examples())
def test_generated_input_runs_or_gets_one_error_line(ex):
    _check(ex)


@pytest.mark.slow
@settings(max_examples=40, derandomize=True, database=None, deadline=None, suppress_health_check=list(HealthCheck))
@given(fuzzing.table_examples())
def test_generated_2d_input_runs_or_gets_one_error_line(ex):
    """2-D scenes (tables, heaps, sources, schemes) mutated the same way."""
    _check(ex)
