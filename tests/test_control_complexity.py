"""No function in gateway/control/ above cyclomatic complexity 15, as radon measures it.

The decision core is meant to be read in one sitting; a function that grows past the bound
fails here with its name, file and figure, every offender at once.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from radon.complexity import cc_visit
from radon.visitors import Function

CONTROL = Path(__file__).resolve().parents[1] / "gateway" / "control"
BOUND = 15


def _functions(blocks: list[object]) -> Iterator[Function]:
    """Every function radon found, methods and nested functions included."""
    for block in blocks:
        if isinstance(block, Function):
            yield block
            yield from _functions(block.closures)


def test_no_function_in_control_is_above_the_bound() -> None:
    measured = {
        (path.name, function.fullname, function.lineno): function.complexity
        for path in sorted(CONTROL.glob("*.py"))
        for function in _functions(cc_visit(path.read_text(encoding="utf-8")))
    }
    assert len(measured) > 100  # the package was read, not an empty directory
    above = [
        f"{name}:{line} {function} {complexity}"
        for (name, function, line), complexity in measured.items()
        if complexity > BOUND
    ]
    assert not above, f"cyclomatic complexity above {BOUND}:\n" + "\n".join(above)
