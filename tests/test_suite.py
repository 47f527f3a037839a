"""The suite's own budget (tests/conftest.py): from an empty cache, a whole tier that
compiles more distinct programs than ``PROGRAM_BUDGET`` says fails; a partial run, or
one that started with a warm cache (whose new entries do not count the programs it
loaded), is not judged."""

from types import SimpleNamespace

import pytest

import conftest


def _config(args_source, all_tier=True, keyword="", markexpr=""):
    options = {"--all": all_tier, "keyword": keyword, "markexpr": markexpr}
    return SimpleNamespace(args_source=args_source, getoption=options.__getitem__)


def test_the_budget_judges_whole_tiers_from_an_empty_cache(monkeypatch):
    monkeypatch.setattr(conftest, "_CACHE_AT_START", set())
    whole = _config(pytest.Config.ArgsSource.TESTPATHS)
    budget = conftest.PROGRAM_BUDGET["all"]
    assert conftest._budget_verdict(whole, budget).startswith("within the all tier's budget")
    assert conftest._budget_verdict(whole, budget + 1).startswith("OVER the all tier's budget")
    quick = _config(pytest.Config.ArgsSource.TESTPATHS, all_tier=False)
    over = conftest.PROGRAM_BUDGET["quick"] + 1
    assert conftest._budget_verdict(quick, over).startswith("OVER the quick tier's budget")
    # Not judged: chosen paths, -k or -m, or a cache that was not empty.
    assert conftest._budget_verdict(_config(pytest.Config.ArgsSource.ARGS), over) is None
    keyword = _config(pytest.Config.ArgsSource.TESTPATHS, keyword="gait")
    assert conftest._budget_verdict(keyword, over) is None
    monkeypatch.setattr(conftest, "_CACHE_AT_START", {"jit_step_map-0-cache"})
    assert conftest._budget_verdict(whole, budget + 1) is None
