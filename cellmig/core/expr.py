"""A safe evaluator for formulas given in configs (never `eval`).

The formula is parsed with `ast` and only an allow-list is accepted: numbers, the named
variables, + − * / ** %, unary ±, comparisons, `a if c else b`, and calls of a fixed set
of numpy functions by bare name. Attribute access, subscripts, imports, lambdas,
comprehensions and any other name are rejected with a message that says what was found.
The compiled formula evaluates on numpy arrays, so it vectorises over points.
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
CONSTANTS = {"pi": np.pi, "e": np.e}
_BIN = {ast.Add: op.add, ast.Sub: op.sub, ast.Mult: op.mul, ast.Div: op.truediv, ast.Pow: op.pow, ast.Mod: op.mod}
_UN = {ast.UAdd: op.pos, ast.USub: op.neg}
_CMP = {ast.Lt: op.lt, ast.LtE: op.le, ast.Gt: op.gt, ast.GtE: op.ge}


class UnsafeExpression(ValueError):
    pass


class Expression:
    def __init__(self, text: str, variables=("x", "y", "z")):
        self.text = str(text)
        self.variables = tuple(variables)
        try:
            tree = ast.parse(self.text, mode="eval")
        except SyntaxError as exc:
            raise UnsafeExpression(f"formula {self.text!r} is not valid: {exc.msg}") from None
        self._check(tree.body)
        self.tree = tree.body

    def _check(self, node):
        if isinstance(node, ast.Constant):
            if not isinstance(node.value, (int, float)) or isinstance(node.value, bool):
                raise UnsafeExpression(f"formula {self.text!r}: only numbers are allowed as constants")
        elif isinstance(node, ast.Name):
            if node.id not in self.variables and node.id not in CONSTANTS:
                raise UnsafeExpression(f"formula {self.text!r}: unknown name {node.id!r} "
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
                raise UnsafeExpression(f"formula {self.text!r}: call of {what!r} is not allowed "
                                       f"(allowed: {', '.join(sorted(FUNCTIONS))})")
            if node.keywords:
                raise UnsafeExpression(f"formula {self.text!r}: keyword arguments are not allowed")
            for a in node.args:
                self._check(a)
        else:
            raise UnsafeExpression(f"formula {self.text!r}: {type(node).__name__} is not allowed "
                                   "(only arithmetic, comparisons and allowed functions)")

    def __call__(self, **values):
        return self._eval(self.tree, values)

    def _eval(self, n, env):
        if isinstance(n, ast.Constant):
            return n.value
        if isinstance(n, ast.Name):
            return env[n.id] if n.id in env else CONSTANTS[n.id]
        if isinstance(n, ast.BinOp):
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
            return result
        if isinstance(n, ast.IfExp):
            return np.where(self._eval(n.test, env), self._eval(n.body, env), self._eval(n.orelse, env))
        if isinstance(n, ast.Call):
            return FUNCTIONS[n.func.id](*[self._eval(a, env) for a in n.args])
        raise UnsafeExpression(type(n).__name__)  # unreachable after _check
