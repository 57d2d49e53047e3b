"""Scene-file reading shared by both dimensions: TOML files, `section.key=value` overrides, typed keys,
and the expression language of fields (R0, h0, sources) and of output times (event names)."""
from __future__ import annotations

import ast
import math
import operator
import tomllib
from pathlib import Path

import numpy as np

from fem.core.errors import SceneError

_TYPES = {"float": (int, float), "int": (int,), "str": (str,), "bool": (bool,), "tuple": (list, tuple),
          "str | None": (str,), "float | str": (int, float, str)}


def typed(section: str, key: str, value, annotation: str):
    expected = _TYPES[annotation]
    if isinstance(value, bool) and annotation in ("float", "int", "float | str"):
        raise SceneError(f"{section}.{key} must be a number, got {value!r}")
    if not isinstance(value, expected):
        raise SceneError(f"{section}.{key} must be of type {annotation}, got {type(value).__name__} {value!r}")
    if annotation in ("float", "float | str") and not isinstance(value, str):
        value = float(value)
        if not math.isfinite(value):
            raise SceneError(f"{section}.{key} must be finite, got {value}")
    if annotation == "tuple":
        value = tuple(value)
    return value


def section(cls, name: str, raw: dict, typed_value=None):
    """A scene section, the dataclass `cls`, from its TOML table: unknown keys refused, each value typed
    by `typed_value(section, key, value, annotation)` (default `typed`)."""
    known = {f.name: f for f in cls.__dataclass_fields__.values()}
    bad = set(raw) - set(known)
    if bad:
        raise SceneError(f"unknown key(s) {sorted(bad)} in [{name}]; allowed: {sorted(known)}")
    typed_value = typed_value or typed
    return cls(**{k: typed_value(name, k, v, known[k].type) for k, v in raw.items()})


FIELD_FUNCTIONS = {"exp": np.exp, "log": np.log, "sqrt": np.sqrt, "abs": np.abs, "tanh": np.tanh,
                    "sin": np.sin, "cos": np.cos, "min": np.minimum, "max": np.maximum}
_FIELD_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
              ast.Pow: operator.pow}
_FIELD_HELP = ("numbers, x, L, + - * / **, parentheses and the functions " + ", ".join(FIELD_FUNCTIONS))


def field_help(names) -> str:
    return _FIELD_HELP.replace("x, L", ", ".join(names))


def parse_field(expr: str, key: str, names=("x", "L")):
    try:
        tree = ast.parse(expr, mode="eval").body
    except SyntaxError:
        raise SceneError(f"{key} = {expr!r} is not a valid expression; it may use {field_help(names)}") from None
    check_field(tree, key, expr, tuple(names))
    return tree


def check_field(node, key, expr, names=("x", "L")) -> None:
    """The expression uses only what eval_field knows (checked once, before any run)."""
    ok = (isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool)) \
        or (isinstance(node, ast.Name) and node.id in names)
    if isinstance(node, ast.BinOp) and type(node.op) in _FIELD_OPS:
        check_field(node.left, key, expr, names), check_field(node.right, key, expr, names)
        ok = True
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        check_field(node.operand, key, expr, names)
        ok = True
    elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in FIELD_FUNCTIONS \
            and not node.keywords and len(node.args) == (2 if node.func.id in ("min", "max") else 1):
        for arg in node.args:
            check_field(arg, key, expr, names)
        ok = True
    if not ok:
        raise SceneError(f"{key} = {expr!r}: {ast.unparse(node)!r} is not allowed; it may use {field_help(names)}")


def eval_field(node, names):
    if isinstance(node, ast.Constant):
        return float(node.value)
    if isinstance(node, ast.Name):
        return names[node.id]
    if isinstance(node, ast.BinOp):
        return _FIELD_OPS[type(node.op)](eval_field(node.left, names), eval_field(node.right, names))
    if isinstance(node, ast.UnaryOp):
        v = eval_field(node.operand, names)
        return -v if isinstance(node.op, ast.USub) else v
    return FIELD_FUNCTIONS[node.func.id](*(eval_field(a, names) for a in node.args))


def evaluate_time(expr, events: dict) -> float:
    """A number, or an arithmetic expression of the event names (t1, t_exit, t2, t_end)."""
    if isinstance(expr, bool):
        raise SceneError(f"output time {expr!r} is not a number")
    if isinstance(expr, (int, float)):
        value = float(expr)
    elif isinstance(expr, str):
        try:
            value = float(_eval(ast.parse(expr, mode="eval").body, events))
        except SceneError:
            raise
        except (SyntaxError, TypeError, ArithmeticError, RecursionError, ValueError) as exc:
            raise SceneError(f"output time {expr!r} is not a valid expression ({exc.__class__.__name__})") from None
    else:
        raise SceneError(f"output time {expr!r} must be a number or a string")
    if not math.isfinite(value):
        raise SceneError(f"output time {expr!r} is not finite")
    return value


_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}


def _eval(node, names):
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return node.value
    if isinstance(node, ast.Name):
        if node.id not in names:
            raise SceneError(f"unknown name {node.id!r} in an output time; known: {sorted(names)}")
        return names[node.id]
    if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
        return _OPS[type(node.op)](_eval(node.left, names), _eval(node.right, names))
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return -_eval(node.operand, names)
    raise SceneError("output times allow numbers, event names, + - * / and parentheses only")


def read_toml(path: str | Path, what: str = "scene") -> dict:
    """The table of a TOML file; a missing, unreadable, malformed or empty file is a SceneError."""
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"{what} file {str(p)!r} does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{p}: malformed TOML ({exc})") from None
    except UnicodeDecodeError:
        raise SceneError(f"{p}: not a text file") from None
    if not data:
        raise SceneError(f"{p}: the {what} file is empty")
    return data


def apply_override(data: dict, item: str) -> None:
    key, sep, raw = item.partition("=")
    section, dot, name = key.strip().partition(".")
    if not sep or not dot or not name:
        raise SceneError(f"--set expects section.key=value, got {item!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    data.setdefault(section, {})
    if not isinstance(data[section], dict):
        raise SceneError(f"[{section}] must be a table")
    data[section][name] = value
