"""Exact derivatives of a user's model, built once from Drake's symbolic
expressions and compiled to numpy.

A :class:`ControlAffineModel` that defines only f and g gets its Jacobians
(and the exact SQP its second derivatives) from here rather than from autodiff
knot by knot: f̄(x, u) = f(x) + g(x) u is evaluated once on
``pydrake.symbolic`` variables, differentiated with ``symbolic.Jacobian``, and
each expression tree is turned into Python source, one numpy operation per
node, shared subexpressions computed once. The generated functions evaluate a
whole horizon in one pass over arrays of knots (as a hand-written
``*_batch`` method would), and a scalar twin with ``math`` functions steps one
knot (for rollouts). Models whose f or g the symbolic engine cannot trace
(a Python ``if``, ``min`` or ``max`` on the state) raise on the way; the model
then keeps autodiff.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.symbolic import (
    Expression,
    ExpressionKind,
    FormulaKind,
    Jacobian,
    MakeVectorVariable,
    Variable,
)

#: A trace with more nodes than this is left to autodiff: the generated
#: source would be large and slow to compile.
MAX_NODES = 20000

_UNARY = {
    ExpressionKind.Sin: "sin",
    ExpressionKind.Cos: "cos",
    ExpressionKind.Tan: "tan",
    ExpressionKind.Asin: "asin",
    ExpressionKind.Acos: "acos",
    ExpressionKind.Atan: "atan",
    ExpressionKind.Sinh: "sinh",
    ExpressionKind.Cosh: "cosh",
    ExpressionKind.Tanh: "tanh",
    ExpressionKind.Exp: "exp",
    ExpressionKind.Log: "log",
    ExpressionKind.Sqrt: "sqrt",
    ExpressionKind.Abs: "fabs",
    ExpressionKind.Ceil: "ceil",
    ExpressionKind.Floor: "floor",
}
_BINARY = {
    ExpressionKind.Atan2: "atan2",
    ExpressionKind.Min: "min",
    ExpressionKind.Max: "max",
    ExpressionKind.Pow: "pow",
}
# numpy spells some of math's functions differently.
_NUMPY_NAMES = {
    "asin": "arcsin",
    "acos": "arccos",
    "atan": "arctan",
    "atan2": "arctan2",
    "min": "minimum",
    "max": "maximum",
    "pow": "power",
}
_RELATIONS = {
    FormulaKind.Eq: "==",
    FormulaKind.Neq: "!=",
    FormulaKind.Gt: ">",
    FormulaKind.Geq: ">=",
    FormulaKind.Lt: "<",
    FormulaKind.Leq: "<=",
}
_ZERO = "0.0"


class NotTraceableError(ValueError):
    """f or g cannot be traced or compiled symbolically."""


class CompiledFunction:
    """A function generated from symbolic expressions. It keeps its source,
    so it pickles (the sweep sends models to worker processes).

    Args:
        name: The generated function's name.
        source: Its Python source.

    Attributes:
        function: The compiled function itself, for a caller that calls it
            many times a sample (a rollout's knots) without this wrapper's
            call.
    """

    def __init__(self, name, source):
        self.name, self.source = name, source
        self.function = _compile(name, source)

    def __call__(self, *args):
        return self.function(*args)

    def __getstate__(self):
        return {"name": self.name, "source": self.source}

    def __setstate__(self, state):
        self.__init__(state["name"], state["source"])


def _compile(name, source):
    namespace = {"np": np, "math": math}
    exec(compile(source, f"<drake_deepmpc.models.symbolic {name}>", "exec"), namespace)
    return namespace[name]


class _Emitter:
    """Python source for expression trees over the columns of ``z``: numpy
    over an array of knots (``vectorized``) or ``math`` over one knot."""

    def __init__(self, variables, vectorized):
        self._columns = {v.get_id(): j for j, v in enumerate(variables)}
        self._vectorized = vectorized
        self._memo = {}
        self.constants = set()  # the literals emit() returned
        self.columns = set()  # the columns of z emit() read
        self.lines = []
        self._nodes = 0

    def emit(self, e) -> str:
        """The name (or literal) holding the value of ``e``."""
        kind = e.get_kind()
        if kind == ExpressionKind.Constant:
            return self._constant(float(e.Evaluate()))
        if kind == ExpressionKind.Var:
            column = self._columns[e.Unapply()[1][0].get_id()]
            self.columns.add(column)
            return f"z{column}"
        key = e.to_string()
        if key in self._memo:
            return self._memo[key]
        self._nodes += 1
        if self._nodes > MAX_NODES:
            raise NotTraceableError(f"more than {MAX_NODES} expression nodes")
        value = self._value(kind, e.Unapply()[1])
        if value in self.constants:
            self._memo[key] = value
            return value
        name = f"t{len(self.lines)}"
        self.lines.append(f"    {name} = {value}")
        self._memo[key] = name
        return name

    def _value(self, kind, args):
        if kind == ExpressionKind.Add:
            terms = [self._constant(float(args[0]))] + [self.emit(a) for a in args[1:]]
            terms = [t for t in terms if t != _ZERO]
            return "(" + " + ".join(terms) + ")" if terms else self._constant(0.0)
        if kind == ExpressionKind.Mul:
            factors = [self._constant(float(args[0]))] + [
                self.emit(a) for a in args[1:]
            ]
            if _ZERO in factors:
                return self._constant(0.0)
            factors = [f for f in factors if f != "1.0"] or ["1.0"]
            return "(" + " * ".join(factors) + ")"
        if kind == ExpressionKind.Div:
            numerator = self.emit(args[0])
            if numerator == _ZERO:  # Drake's derivatives carry 0 / (...) terms
                return self._constant(0.0)
            return f"({numerator} / {self.emit(args[1])})"
        if kind in _UNARY:
            return f"{self._function(_UNARY[kind])}({self.emit(args[0])})"
        if kind in _BINARY:
            a, b = self.emit(args[0]), self.emit(args[1])
            if kind == ExpressionKind.Pow and b == "2.0":
                return f"({a} * {a})"
            return f"{self._function(_BINARY[kind])}({a}, {b})"
        if kind == ExpressionKind.IfThenElse:
            # Drake's derivative of |x| (and of min, max) is NaN where the
            # function has a kink; take the one-sided value autodiff takes.
            if args[1].get_kind() == ExpressionKind.NaN:
                return self.emit(args[2])
            if args[2].get_kind() == ExpressionKind.NaN:
                return self.emit(args[1])
            condition = self._formula(args[0])
            a, b = self.emit(args[1]), self.emit(args[2])
            if self._vectorized:
                return f"np.where({condition}, {a}, {b})"
            return f"({a} if {condition} else {b})"
        if kind == ExpressionKind.NaN:
            return "np.nan" if self._vectorized else "math.nan"
        raise NotTraceableError(f"no numpy counterpart for a symbolic {kind.name}")

    def _formula(self, formula) -> str:
        """Source for a Formula: elementwise over knots when vectorized."""
        kind = formula.get_kind()
        if kind in (FormulaKind.True_, FormulaKind.False_):
            return str(kind == FormulaKind.True_)
        args = formula.Unapply()[1]
        if kind in _RELATIONS:
            return f"({self.emit(args[0])} {_RELATIONS[kind]} {self.emit(args[1])})"
        if kind in (FormulaKind.And, FormulaKind.Or):
            operator = " & " if kind == FormulaKind.And else " | "
            return "(" + operator.join(self._formula(f) for f in args) + ")"
        if kind == FormulaKind.Not:
            inner = self._formula(args[0])
            return f"(~{inner})" if self._vectorized else f"(not {inner})"
        raise NotTraceableError(f"no numpy counterpart for a symbolic {kind.name}")

    def _constant(self, value):
        if not np.isfinite(value):
            module = "np" if self._vectorized else "math"
            name = "nan" if np.isnan(value) else "inf"
            return f"({'-' if value < 0 else ''}{module}.{name})"
        literal = repr(value + 0.0)  # −0.0 + 0.0 is 0.0
        self.constants.add(literal)
        return literal

    def _function(self, name):
        if not self._vectorized:
            return name if name in ("min", "max") else f"math.{name}"
        return "np." + _NUMPY_NAMES.get(name, "abs" if name == "fabs" else name)


def _as_expression(value):
    if isinstance(value, Expression):
        return value
    if isinstance(value, Variable):
        return Expression(value)
    return Expression(float(value))


def _batch_function(name, entries, shape, variables):
    """A numpy function of Z (K, len(variables)) returning (K, *shape), from
    ``entries``: (index, expression) pairs (the other entries are zero).
    The constant entries come from a template, the others are computed."""
    emitter = _Emitter(variables, vectorized=True)
    template = np.zeros(shape)
    body = []
    for index, e in entries:
        value = emitter.emit(e)
        if value in emitter.constants:
            template[index] = float(value)
        else:
            body.append(f"    out[:, {', '.join(map(str, index))}] = {value}")
    head = [f"def {name}(Z, _template=np.array({template.tolist()!r})):"]
    head += [f"    z{j} = Z[:, {j}]" for j in sorted(emitter.columns)]
    # A broadcast copy costs a fraction of np.tile at a horizon's few knots.
    head += [f"    out = np.empty((Z.shape[0],) + {shape!r})", "    out[:] = _template"]
    source = "\n".join(head + emitter.lines + body + ["    return out", ""])
    return CompiledFunction(name, source)


def _scalar_function(name, expressions, variables):
    """A ``math`` function of one knot (a sequence of floats) returning the
    list of ``expressions``' values."""
    emitter = _Emitter(variables, vectorized=False)
    values = [emitter.emit(e) for e in expressions]
    head = [
        f"def {name}(z):",
        f"    ({', '.join(f'z{j}' for j in range(len(variables)))},) = z",
    ]
    source = "\n".join(head + emitter.lines + [f"    return [{', '.join(values)}]", ""])
    return CompiledFunction(name, source)


def compile_rows(name, expressions, variables):
    """A numpy function of Z (K, len(variables)) returning ``(K, *shape)`` of the
    array ``expressions`` evaluated at each row (one knot) of Z.

    Args:
        name: The generated function's name.
        expressions: An array of symbolic expressions (any shape).
        variables: The symbolic variables, one per column of Z.

    Raises:
        NotTraceableError: for an expression without a numpy counterpart.
    """
    expressions = np.asarray(expressions, dtype=object)
    entries = [(index, _as_expression(e)) for index, e in np.ndenumerate(expressions)]
    return _batch_function(name, entries, expressions.shape, variables)


class SymbolicDerivatives:
    """f̄, its Jacobian and its weighted Hessians, compiled from symbolic
    expressions ``fbar`` (n,) of the variables ``z`` = (x, u).

    :meth:`of_model` traces them from a model's f and g.

    Args:
        fbar: f̄'s n symbolic expressions.
        z: The symbolic variables (x, u), n+m of them.

    Raises:
        NotTraceableError: when an expression has no numpy counterpart.
    """

    def __init__(self, fbar, z):
        n = len(fbar)
        fbar = np.array([_as_expression(e) for e in fbar])
        jacobian = Jacobian(fbar, z)
        self.dynamics = compile_rows("dynamics", fbar, z)
        self.jacobian = compile_rows("jacobian", jacobian, z)
        # f̄ and its Jacobian in one pass: [f̄ | ∂f̄/∂z], (n, 1 + n + m).
        self.linearization = compile_rows(
            "linearization", np.hstack([fbar.reshape(n, 1), jacobian]), z
        )
        self.step = _scalar_function("step", fbar, z)
        #: Σ_k w_k ∇²f̄_k of the rows of [Z, W], or None where Drake cannot
        #: differentiate the Jacobian again (e.g. the NaN in d|x|/dx at 0).
        self.hessian = None
        try:
            self.hessian = _hessian_function(jacobian, z)
        except (RuntimeError, NotTraceableError):
            pass

    @classmethod
    def of_model(cls, model):
        """The derivatives of ``model``'s f̄(x, u) = f(x) + g(x) u, traced on
        symbolic variables.

        Args:
            model: A :class:`~drake_deepmpc.models.ControlAffineModel`.

        Raises:
            NotTraceableError: when f or g cannot be evaluated on symbolic
                variables or the result has no numpy counterpart.
        """
        n, m = model.num_states, model.num_inputs
        z = MakeVectorVariable(n + m, "z")
        e = np.array([Expression(v) for v in z])
        try:
            # numpy's object loops report floating-point flags that Drake's
            # symbolic arithmetic leaves behind; they say nothing here.
            with np.errstate(all="ignore"):
                fbar = model.f(e[:n]) + np.asarray(model.g(e[:n])) @ e[n:]
            fbar = np.array([_as_expression(v) for v in np.ravel(fbar)])
        except (TypeError, RuntimeError, ValueError, AttributeError) as error:
            raise NotTraceableError(f"f or g does not trace: {error}") from error
        if fbar.shape != (n,):
            raise NotTraceableError(f"f̄ traces to shape {fbar.shape}")
        return cls(fbar, z)


def _hessian_function(jacobian, z):
    """Σ_k w_k ∇²f̄_k as a function of the rows of [Z, W]."""
    n, d = jacobian.shape
    weights = MakeVectorVariable(n, "w")
    entries = []
    for i in range(d):
        for j in range(i, d):
            e = Expression(0.0)
            for k, w in enumerate(weights):
                e += Expression(w) * jacobian[k, i].Differentiate(z[j])
            entries += [((i, j), e)] + ([((j, i), e)] if j > i else [])
    return _batch_function("hessian", entries, (d, d), np.concatenate([z, weights]))
