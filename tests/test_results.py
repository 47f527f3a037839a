"""The one vocabulary of outcomes (inerjax.results.Result): one code and one message a
member, and the words the files wrote before the vocabulary."""

import ast
from pathlib import Path

import inerjax
from inerjax.results import Result

SRC = Path(inerjax.__file__).resolve().parent


def test_every_member_has_its_own_code_and_its_own_message():
    # An Enum makes a member with a repeated value an alias of the first: none may be.
    assert len(Result.__members__) == len(list(Result))
    messages = [r.message for r in Result]
    assert len(set(messages)) == len(messages)
    assert all(isinstance(r, int) and r.message for r in Result)


def test_the_files_write_the_words_they_wrote_before():
    steps = ["ok", "fall", "leg collapse", "no lift-off", "no touch-down"]
    steps += ["alpha out of domain", "scuff", "non-finite state"]
    assert [Result(k).message for k in range(8)] == steps
    assert inerjax.status_name(Result.CONVERGED) == "converged"
    assert inerjax.status_name(Result.STEP_FAILURE, Result.SCUFF) == "step failure: scuff"
    assert Result.UNSTABLE.message == "unstable (floquet_max >= 1)"
    assert Result.message_of(999) == "unknown"
    # Printed, a member is its message (an optimiser start's status in a notebook).
    assert f"{Result.STALLED}" == str(Result.STALLED) == "stalled"
    assert f"{Result.NO_GAIT:d}" == str(int(Result.NO_GAIT))


def test_no_module_keeps_a_status_table_of_its_own():
    # The tables the vocabulary replaced: a dict from codes to names, anywhere.
    tables = []
    for path in SRC.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict):
                names = [t.id for t in node.targets if isinstance(t, ast.Name)]
                tables += [f"{path.name}: {n}" for n in names if n.endswith("_NAMES")]
    assert tables == []


def test_the_traced_programs_and_the_kept_calls_are_keyed_on_the_vocabulary():
    # The codes are compiled into the programs and kept in run folders: an edit of
    # results.py must trace afresh and recompute, as an edit of robot/ or gait/ does.
    from inerjax import gait, runs
    from inerjax.runs import _checkpoint as checkpoint

    modules = {SRC / "results.py", *(SRC / "robot").glob("*.py"), *(SRC / "gait").glob("*.py")}
    for packages in (gait.TRACED_PACKAGES, checkpoint.COMPUTING_PACKAGES):
        assert set(runs.source_files(packages)) == modules
