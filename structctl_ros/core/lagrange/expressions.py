"""Safe parsing of the user's energy and force expressions into sympy.

The text is tokenized first and only allowed names, :data:`MATH_FUNCTIONS`, real numbers and
``+ - * / ** ^ ( ) ,`` are accepted; ``sympy.parse_expr`` then runs with no builtins and a
restricted namespace. Numeric exponents above ``MAX_NUMERIC_EXPONENT`` are rejected on the
unevaluated tree, before sympy could evaluate them.
"""
from __future__ import annotations

import io
import math
import tokenize
from types import MappingProxyType
from typing import Any, Mapping

import sympy
from sympy.parsing.sympy_parser import auto_number, convert_xor, parse_expr

from ..errors import ConfigError, describe

__all__ = ["MATH_FUNCTIONS", "MAX_EXPR_CHARS", "MAX_NUMERIC_EXPONENT", "parse_expression", "real_symbol"]

#: functions and constants usable in the expressions (nothing else is in scope)
MATH_FUNCTIONS: Mapping[str, Any] = MappingProxyType({
    name: getattr(sympy, name) for name in (
        "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
        "exp", "log", "sqrt", "Abs", "sign", "pi")
})
#: longest accepted expression text (characters)
MAX_EXPR_CHARS = 20000
#: largest accepted ``|exponent|`` of a numeric power
MAX_NUMERIC_EXPONENT = 1000
_OPERATORS = frozenset({"+", "-", "*", "/", "**", "^", "(", ")", ","})
#: the only globals visible to the generated code (number wrappers of ``auto_number`` and the
#: unevaluated operators used by ``evaluate=False``); no builtins
_SAFE_GLOBALS = {"__builtins__": {}, **{k: getattr(sympy, k) for k in (
    "Integer", "Float", "Rational", "Add", "Mul", "Pow", "Symbol")}}


def real_symbol(name: str) -> sympy.Symbol:
    """The real sympy symbol every model name is represented by."""
    return sympy.Symbol(name, real=True)


def _check_tokens(text: str, field_name: str, allowed: Mapping[str, Any],
                  forbidden: Mapping[str, str]) -> None:
    try:
        tokens = list(tokenize.generate_tokens(io.StringIO(text).readline))
    except (tokenize.TokenError, SyntaxError, IndentationError) as exc:
        raise ConfigError(field_name, f"expected a valid expression, got {describe(text)} ({exc})") from None
    for tok in tokens:
        if tok.type in (tokenize.NEWLINE, tokenize.NL, tokenize.ENDMARKER, tokenize.INDENT,
                        tokenize.DEDENT):
            continue
        if tok.type == tokenize.NAME:
            if tok.string in allowed or tok.string in MATH_FUNCTIONS:
                continue
            if tok.string in forbidden:
                raise ConfigError(field_name, f"symbol {tok.string!r} ({forbidden[tok.string]}) "
                                              "is not allowed in this expression")
            choices = sorted(allowed)
            raise ConfigError(field_name, f"unknown symbol {tok.string!r}; expected one of "
                                          f"{choices[:12]}{'...' if len(choices) > 12 else ''} or a math "
                                          "function (sin, cos, exp, sqrt, ...)")
        if tok.type == tokenize.NUMBER:
            if tok.string[-1] in "jJ":
                raise ConfigError(field_name, f"expected real numbers, got imaginary literal {tok.string!r}")
            continue
        if tok.type == tokenize.OP and tok.string in _OPERATORS:
            continue
        raise ConfigError(field_name, f"unsupported token {tok.string!r} in {describe(text)}; expected "
                                      "numbers, names, + - * / ** ^ ( ) and commas")


def _check_powers(expr: sympy.Basic, field_name: str) -> None:
    for node in sympy.preorder_traversal(expr):
        if isinstance(node, sympy.Pow) and node.exp.is_number:
            try:
                big = abs(complex(node.exp.evalf(15))) > MAX_NUMERIC_EXPONENT
            except (TypeError, ValueError):
                big = True
            if big:
                raise ConfigError(field_name, f"numeric exponent too large in {describe(str(node))}; "
                                              f"expected |exponent| <= {MAX_NUMERIC_EXPONENT}")


def parse_expression(text, field_name: str, allowed: Mapping[str, sympy.Symbol], *,
                     forbidden: Mapping[str, str] | None = None) -> sympy.Expr:
    """Parse one expression safely.

    Parameters
    ----------
    text : str or int or float
        The expression (numbers are accepted as constants).
    field_name : str
        Config field used in error messages, e.g. ``"kinetic"``.
    allowed : mapping name -> sympy.Symbol
        The only names (besides :data:`MATH_FUNCTIONS`) that may appear.
    forbidden : mapping name -> str, optional
        Known names that are not allowed here, with a description for the message.

    Returns
    -------
    sympy.Expr

    Raises
    ------
    ConfigError
        Unknown or forbidden symbol, syntax error, non-real constant, huge exponent.
    """
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise ConfigError(field_name, f"expected an expression string, got {type(text).__name__} {describe(text)}")
    if not isinstance(text, str):
        if not math.isfinite(text):
            raise ConfigError(field_name, f"expected a finite number, got {text!r}")
        return sympy.nsimplify(text) if isinstance(text, int) else sympy.Float(text)
    if not text.strip():
        raise ConfigError(field_name, "expected an expression, got an empty string")
    if len(text) > MAX_EXPR_CHARS:
        raise ConfigError(field_name, f"expected at most {MAX_EXPR_CHARS} characters, got {len(text)}")
    _check_tokens(text, field_name, allowed, forbidden or {})
    local = dict(MATH_FUNCTIONS)
    local.update(allowed)
    trans = (auto_number, convert_xor)
    try:
        raw = parse_expr(text, local_dict=dict(local), global_dict=dict(_SAFE_GLOBALS),
                         transformations=trans, evaluate=False)
        _check_powers(raw, field_name)
        expr = parse_expr(text, local_dict=dict(local), global_dict=dict(_SAFE_GLOBALS),
                          transformations=trans)
    except ConfigError:
        raise
    except Exception as exc:  # SyntaxError, TypeError (wrong arity) ... from user text
        raise ConfigError(field_name, f"expected a valid expression, got {describe(text)} "
                                      f"({type(exc).__name__}: {exc})") from None
    if not isinstance(expr, sympy.Expr):
        raise ConfigError(field_name, f"expected a scalar expression, got {describe(text)}")
    if expr.has(sympy.I, sympy.zoo, sympy.nan, sympy.oo, -sympy.oo):
        raise ConfigError(field_name, f"expected a real finite expression, got {describe(str(expr))}")
    return expr
