"""Every Python example in the README runs as written and prints what the README says.

Each ``python`` block is executed in a fresh namespace whose ``print`` records what
every call prints. A ``print(...)`` call whose last line carries a trailing comment
that states numbers is then compared with the numbers it printed:

* the stated part of the comment is what follows its last ``=`` (``sqrt(2 D t) =
  25 mm``: the left side names the quantity) and precedes its first ``:`` (``1.0: all
  dark``: the rest explains); it ends at the first word that is neither a number nor
  a unit, so ``25 mm after 1 ms`` states one number;
* numbers are compared in order with the numbers in the printed text (tuples and
  arrays included), and the counts must agree; ``...`` alone stands for a printed
  value the README does not state;
* a number agrees when it is within half a unit of its last written digit
  (``0.35`` covers 0.345–0.355, ``2e-7`` covers 1.5e-7–2.5e-7, ``350`` covers
  349.5–350.5); a number followed by ``...`` is truncated (``0.318...`` covers
  0.318 ≤ x < 0.319); ``± t`` after a number gives the tolerance explicitly;
* a unit after a number scales it to the SI value printed (``25 mm`` is 0.025 m);
  ``px`` and SI units scale by one.

Comments without numbers (``# eq:analytic``) are not checked, nor are comments on
lines other than ``print`` calls.
"""

from __future__ import annotations

import ast
import builtins
import io
import re
import sys
import tokenize
from decimal import Decimal
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"
_TEXT = README.read_text(encoding="utf-8")
_MATCHES = list(re.finditer(r"```python\n(.*?)```", _TEXT, flags=re.S))
BLOCKS = [m.group(1) for m in _MATCHES]
FIRST_LINES = [_TEXT[: m.start(1)].count("\n") + 1 for m in _MATCHES]  # README line of each block

# scale of a unit word to the SI value (or pixels) that the examples print
UNITS = {
    "m": 1.0, "mm": 1e-3, "µm": 1e-6, "um": 1e-6,
    "s": 1.0, "ms": 1e-3, "µs": 1e-6, "us": 1e-6,
    "Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "Pa/m": 1.0,
    "m²/s": 1.0, "m2/s": 1.0, "px": 1.0,
}
_NUMBER = r"[-+−]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+−]?\d+)?"
_TOKEN = re.compile(
    rf"(?P<num>{_NUMBER})(?P<trunc>\.\.\.|…)?"
    r"|(?P<skip>\.\.\.|…)"
    r"|(?P<pm>±)"
    r"|(?P<sep>[(),\[\]])"
    r"|(?P<word>[^\s,()\[\]]+)"
)


def _float(text: str) -> float:
    return float(text.replace("−", "-"))


def _last_digit(text: str) -> float:
    """Value of one unit in the last written digit of a number literal."""
    return 10.0 ** Decimal(text.replace("−", "-")).as_tuple().exponent


def stated_numbers(comment: str) -> list[tuple[float, float, float] | None]:
    """Expected values ``(low, high, scale)`` stated by a comment; ``None`` for ``...``.

    ``low <= printed <= high`` must hold; ``scale`` is the size of the written value
    used only for the round-off slack.
    """
    text = comment.split("=")[-1].split(":")[0]
    out: list[tuple[float, float, float] | None] = []
    last = None  # index in `out` of the number a unit or ± may follow
    tokens = list(_TOKEN.finditer(text))
    k = 0
    while k < len(tokens):
        tok = tokens[k]
        if tok["num"]:
            value, unit = _float(tok["num"]), _last_digit(tok["num"])
            if tok["trunc"]:  # the written digits are a prefix of the printed value
                low, high = (value, value + unit) if value >= 0 else (value - unit, value)
            else:
                low, high = value - unit / 2, value + unit / 2
            out.append((low, high, abs(value)))
            last = len(out) - 1
        elif tok["skip"]:
            out.append(None)
            last = None
        elif tok["pm"]:
            if last is None or k + 1 >= len(tokens) or not tokens[k + 1]["num"]:
                raise ValueError(f"`±` must sit between two numbers in {comment!r}")
            value = (out[last][0] + out[last][1]) / 2
            tol = _float(tokens[k + 1]["num"])
            out[last] = (value - tol, value + tol, abs(value))
            k += 1
        elif tok["sep"]:
            pass
        elif tok["word"] in UNITS:
            if last is not None:
                f = UNITS[tok["word"]]
                low, high, scale = out[last]
                out[last] = (low * f, high * f, scale * f)
            last = None
        else:
            break
        k += 1
    return out if any(v is not None for v in out) else []


def printed_numbers(text: str) -> list[float]:
    return [_float(m.group()) for m in re.finditer(_NUMBER + r"|nan|inf", text)]


def check_line(comment: str, printed: str) -> list[str]:
    """Disagreements between the numbers a comment states and those printed."""
    expected = stated_numbers(comment)
    got = printed_numbers(printed)
    if len(expected) != len(got):
        return [f"states {len(expected)} numbers, printed {len(got)}"]
    errors = []
    for i, (exp, value) in enumerate(zip(expected, got)):
        if exp is None:
            continue
        low, high, scale = exp
        slack = 1e-12 * max(scale, abs(value))  # printed round-off at a boundary
        if not low - slack <= value <= high + slack:  # NaN never agrees
            errors.append(f"number {i + 1}: printed {value!r}, stated {low!r} to {high!r}")
    return errors


def _print_comments(source: str) -> dict[tuple[int, int], str]:
    """``(first, last)`` lines of every ``print`` call -> the comment on its last line."""
    comments = {
        tok.start[0]: tok.string.lstrip("#").strip()
        for tok in tokenize.generate_tokens(io.StringIO(source).readline)
        if tok.type == tokenize.COMMENT
    }
    out = {}
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
            if node.end_lineno in comments:
                out[(node.lineno, node.end_lineno)] = comments[node.end_lineno]
    return out


def run_block(index: int) -> list[tuple[int, str]]:
    """Execute README block ``index``; return ``(line, text)`` of every print call."""
    name = f"README.md[python block {index}]"
    calls = []

    def recording_print(*args, sep=" ", end="\n", file=None, flush=False):
        frame = sys._getframe(1)
        if file is None and frame.f_code.co_filename == name:
            calls.append((frame.f_lineno, sep.join(str(a) for a in args)))
        builtins.print(*args, sep=sep, end=end, file=file, flush=flush)

    exec(compile(BLOCKS[index], name, "exec"), {"__name__": "readme", "print": recording_print})
    return calls


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs_and_prints_the_stated_numbers(index, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    calls = run_block(index)
    errors = []
    for (first, last), comment in _print_comments(BLOCKS[index]).items():
        if not stated_numbers(comment):
            continue
        printed = [text for line, text in calls if first <= line <= last]
        where = f"README.md line {FIRST_LINES[index] + last - 1} (# {comment})"
        if not printed:
            errors.append(f"{where}: never printed")
        for text in printed:
            errors += [f"{where}: {e}; printed {text!r}" for e in check_line(comment, text)]
    assert not errors, "\n".join(errors)


@pytest.mark.parametrize(
    "comment, printed, agrees",
    [
        ("(350, 160) 0.318... 0.77 s", "(350, 160) 0.3181995748545223 0.7699570312499994", True),
        ("(350, 160) 0.318... 0.77 s", "(350, 160) 0.3179 0.77", False),  # truncation
        ("sqrt(2 D t) = 25 mm after 1 ms", "0.02522695284232808", True),
        ("sqrt(2 D t) = 25 mm after 1 ms", "0.0256", False),
        ("0.35, -0.20 px", "0.3505532005974277 -0.2006701005918797", True),
        ("0.35, -0.20 px", "0.3505532005974277 -0.21", False),
        ("..., 1.0, 2e-7, 5e4", "2437 1.0 1.9999999999999996e-07 50000.00000000019", True),
        ("..., 1.0, 2e-7, 5e4", "2437 1.0 2.6e-07 50000.0", False),
        ("1.0: all dark", "1.0", True),
        ("1.0: all dark", "0.9", False),
        ("2.0 ± 0.2", "1.85", True),
        ("2.0", "1.85", False),
        ("2.0", "2.0 3.0", False),  # the counts differ
    ],
)
def test_comment_rule(comment, printed, agrees):
    assert (not check_line(comment, printed)) is agrees


@pytest.mark.parametrize("comment", ["eq:analytic", "('diffusion',): no velocity", "the paper's cell"])
def test_comments_without_numbers_are_not_checked(comment):
    assert stated_numbers(comment) == []
