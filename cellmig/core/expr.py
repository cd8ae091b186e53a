"""A safe evaluator for formulas given in configs (never `eval`).

The formula is parsed with `ast` and only an allow-list is accepted: numbers, the named
variables, + − * / ** %, unary ±, comparisons, `a if c else b`, and calls of a fixed set
of numpy functions by bare name (with their number of arguments). Attribute access,
subscripts, imports, lambdas, comprehensions and any other name are rejected with a
message that says what was found. The compiled formula evaluates on numpy arrays, so it
vectorises over points.

A formula cannot hang or exhaust the machine (a config is untrusted input):
- every number is a float64 (Python integers would make `9**9**9` a big integer computed
  for hours in C, deaf to signals); arithmetic is IEEE: overflow gives inf, never an
  exception or a big number;
- the text, the number of nodes and the nesting depth are bounded (checked before any
  recursion over the tree, so deep nesting cannot blow Python's or the parser's stack);
- constant parts are folded once: a constant that overflows (inf/NaN) and a constant
  exponent beyond MAX_EXPONENT are errors at parse time;
- evaluation costs O(nodes × points) and holds at most a few arrays of the points' size.
Whether a formula is finite on a domain is checked by `require_finite` on sample points.
"""
from __future__ import annotations

import ast
import operator as op

import numpy as np

FUNCTIONS = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log, "sqrt": np.sqrt,
    "tanh": np.tanh, "arctan": np.arctan, "abs": np.abs, "minimum": np.minimum, "maximum": np.maximum,
    "clip": np.clip, "where": np.where, "heaviside": lambda x: np.heaviside(x, 0.5),
}
ARITY = {"minimum": 2, "maximum": 2, "clip": 3, "where": 3}   # every other function takes 1
CONSTANTS = {"pi": np.float64(np.pi), "e": np.float64(np.e)}
_BIN = {ast.Add: op.add, ast.Sub: op.sub, ast.Mult: op.mul, ast.Div: op.truediv, ast.Pow: op.pow, ast.Mod: op.mod}
_UN = {ast.UAdd: op.pos, ast.USub: op.neg}
_CMP = {ast.Lt: op.lt, ast.LtE: op.le, ast.Gt: op.gt, ast.GtE: op.ge}

MAX_LENGTH = 2000      # characters of the formula
MAX_NODES = 500        # nodes of its syntax tree
MAX_DEPTH = 60         # nesting of the tree (a + b + c + … nests one level per term)
MAX_EXPONENT = 1000.0  # |constant exponent| of **


class UnsafeExpression(ValueError):
    pass


def _depth_and_size(tree) -> tuple[int, int]:
    """Depth and node count of an ast tree without recursion (the tree may be deep)."""
    depth, size, stack = 0, 0, [(tree, 1)]
    while stack:
        node, d = stack.pop()
        size += 1
        depth = max(depth, d)
        if size > MAX_NODES or depth > MAX_DEPTH:
            break
        stack.extend((c, d + 1) for c in ast.iter_child_nodes(node))
    return depth, size


class Expression:
    def __init__(self, text: str, variables=("x", "y", "z")):
        self.text = str(text)
        self.variables = tuple(variables)
        if len(self.text) > MAX_LENGTH:
            raise UnsafeExpression(f"formula of {len(self.text)} characters is too long "
                                   f"(at most {MAX_LENGTH})")
        try:
            tree = ast.parse(self.text, mode="eval")
        except SyntaxError as exc:
            raise UnsafeExpression(f"formula {self._short()} is not valid: {exc.msg}") from None
        except (MemoryError, RecursionError, ValueError) as exc:
            # the parser's own stack (e.g. thousands of nested unary minus signs) or a NUL byte
            raise UnsafeExpression(f"formula {self._short()} is not valid: too deeply nested or malformed "
                                   f"({type(exc).__name__})") from None
        depth, size = _depth_and_size(tree.body)
        if size > MAX_NODES:
            raise UnsafeExpression(f"formula {self._short()} is too large (more than {MAX_NODES} terms, "
                                   "numbers and operators)")
        if depth > MAX_DEPTH:
            raise UnsafeExpression(f"formula {self._short()} is nested too deeply (more than {MAX_DEPTH} levels)")
        self._check(tree.body)
        self.tree = self._fold(tree.body)

    def _short(self) -> str:
        return repr(self.text if len(self.text) <= 80 else self.text[:60] + " … " + self.text[-12:])

    def _check(self, node):
        if isinstance(node, ast.Constant):
            if not isinstance(node.value, (int, float)) or isinstance(node.value, bool):
                raise UnsafeExpression(f"formula {self._short()}: only numbers are allowed as constants")
        elif isinstance(node, ast.Name):
            if node.id not in self.variables and node.id not in CONSTANTS:
                raise UnsafeExpression(f"formula {self._short()}: unknown name {node.id!r} "
                                       f"(variables {', '.join(self.variables)}; constants pi, e)")
        elif isinstance(node, ast.BinOp) and type(node.op) in _BIN:
            self._check(node.left)
            self._check(node.right)
        elif isinstance(node, ast.UnaryOp) and type(node.op) in _UN:
            self._check(node.operand)
        elif isinstance(node, ast.Compare) and all(type(o) in _CMP for o in node.ops):
            self._check(node.left)
            for c in node.comparators:
                self._check(c)
        elif isinstance(node, ast.IfExp):
            for c in (node.test, node.body, node.orelse):
                self._check(c)
        elif isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
                what = ast.unparse(node.func)
                raise UnsafeExpression(f"formula {self._short()}: call of {what!r} is not allowed "
                                       f"(allowed: {', '.join(sorted(FUNCTIONS))})")
            if node.keywords:
                raise UnsafeExpression(f"formula {self._short()}: keyword arguments are not allowed")
            n = ARITY.get(node.func.id, 1)
            if len(node.args) != n or any(isinstance(a, ast.Starred) for a in node.args):
                raise UnsafeExpression(f"formula {self._short()}: {node.func.id}() takes {n} argument"
                                       f"{'s' if n > 1 else ''}, got {len(node.args)}")
            for a in node.args:
                self._check(a)
        else:
            raise UnsafeExpression(f"formula {self._short()}: {type(node).__name__} is not allowed "
                                   "(only arithmetic, comparisons and allowed functions)")

    # -- constants as floats, folded once ------------------------------------------------
    def _fold(self, n):
        """The tree with every number a float64 and every variable-free part evaluated."""
        if isinstance(n, ast.Constant):
            try:
                v = np.float64(float(n.value))
            except OverflowError:   # an integer literal beyond the float range
                raise UnsafeExpression(f"formula {self._short()}: the number {str(n.value)[:20]}… "
                                       "is beyond the float range") from None
            return self._constant(v, n)
        if isinstance(n, ast.Name):
            return self._constant(CONSTANTS[n.id], n) if n.id in CONSTANTS else n
        for field, value in ast.iter_fields(n):
            if isinstance(value, ast.AST) and not isinstance(value, (ast.operator, ast.unaryop, ast.cmpop)):
                setattr(n, field, self._fold(value))
            elif isinstance(value, list):
                setattr(n, field, [self._fold(v) if isinstance(v, ast.expr) else v for v in value])
        if isinstance(n, ast.BinOp) and isinstance(n.op, ast.Pow) and isinstance(n.right, ast.Constant) \
                and not abs(n.right.value) <= MAX_EXPONENT:
            raise UnsafeExpression(f"formula {self._short()}: exponent {float(n.right.value):.6g} is too large "
                                   f"(|exponent| <= {MAX_EXPONENT:g})")
        children = [c for c in ast.iter_child_nodes(n) if isinstance(c, ast.expr) and not
                    (isinstance(n, ast.Call) and c is n.func)]
        if children and all(isinstance(c, ast.Constant) for c in children):
            v = np.float64(self._eval(n, {}))
            return self._constant(v, n)
        return n

    def _constant(self, v, node):
        if not np.isfinite(v):
            part = ast.get_source_segment(self.text, node) or ast.unparse(node)
            raise UnsafeExpression(f"formula {self._short()}: the constant part {part[:60]!r} "
                                   f"is not a finite number ({v})")
        return ast.Constant(value=v)

    # -- evaluation ----------------------------------------------------------------------
    def __call__(self, **values):
        """The formula's values (float64; inf/NaN where the arithmetic gives them)."""
        with np.errstate(all="ignore"):
            return self._eval(self.tree, values)

    def _eval(self, n, env):
        if isinstance(n, ast.Constant):
            return n.value
        if isinstance(n, ast.Name):
            return np.asarray(env[n.id], dtype=float) if n.id in env else CONSTANTS[n.id]
        if isinstance(n, ast.BinOp):
            with np.errstate(all="ignore"):
                return _BIN[type(n.op)](self._eval(n.left, env), self._eval(n.right, env))
        if isinstance(n, ast.UnaryOp):
            return _UN[type(n.op)](self._eval(n.operand, env))
        if isinstance(n, ast.Compare):
            left = self._eval(n.left, env)
            result = True
            for o, c in zip(n.ops, n.comparators):
                right = self._eval(c, env)
                result = np.logical_and(result, _CMP[type(o)](left, right))
                left = right
            return np.asarray(result, dtype=float)    # 1.0 / 0.0, so that −(x > 0) is arithmetic
        if isinstance(n, ast.IfExp):
            return np.where(self._eval(n.test, env), self._eval(n.body, env), self._eval(n.orelse, env))
        if isinstance(n, ast.Call):
            with np.errstate(all="ignore"):
                return FUNCTIONS[n.func.id](*[self._eval(a, env) for a in n.args])
        raise UnsafeExpression(type(n).__name__)  # unreachable after _check

    def require_finite(self, points: np.ndarray, where: str = "on the domain", unit: str = "um"):
        """Raise UnsafeExpression naming a point where the formula is not finite.
        points (n, k): columns are the variables in order (missing ones are 0)."""
        points = np.atleast_2d(np.asarray(points, dtype=float))
        env = {name: (points[:, k] if k < points.shape[1] else np.zeros(len(points)))
               for k, name in enumerate(self.variables)}
        try:
            v = np.broadcast_to(np.asarray(self(**env), dtype=float), (len(points),))
        except (ValueError, TypeError, ArithmeticError) as exc:
            raise UnsafeExpression(f"formula {self._short()} cannot be evaluated: {exc}") from None
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            at = ", ".join(f"{name} = {points[i, k]:.6g}" for k, name in enumerate(self.variables)
                           if k < points.shape[1])
            raise UnsafeExpression(f"formula {self._short()} is not finite {where}: {v[i]} at {at} {unit} "
                                   f"({int(bad.sum())} of {len(v)} sample points)")
        return v
