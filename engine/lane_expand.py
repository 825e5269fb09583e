"""Lane blocks: the source transformation behind the lanes kernels (fptmpc.engine.lanes).

A *lane block* is a loop ``for l in range(L):`` (the loop variable must be ``l``, the
bound the module constant ``L``) whose body is assignments only.  :func:`expand_lanes`
rewrites every such block of a module's text into straight-line code, L copies of each
statement side by side (lane 0, 1, …, L−1), with the array stores of the block moved to
its end::

    for l in range(L):              a__0 = w[i, 0] / nw[0]
        a = w[i, l] / nw[l]   -->   a__1 = w[i, 1] / nw[1]     (… up to lane L−1)
        v[i, l] = a * 2.0           _s1__0 = a__0 * 2.0
                                    _s1__1 = a__1 * 2.0
                                    v[i, 0] = _s1__0
                                    v[i, 1] = _s1__1

so every load of the block comes before its first store: LLVM's SLP vectorizer may then
pack the L copies of an operation into one instruction (``vdivpd``/``vmulpd`` on ymm)
without proving that the arrays do not overlap.  Each lane computes exactly the
operations of the scalar statement, in the same order: packing changes no bit.

Rules (the lanes template keeps them; :func:`expand_lanes` refuses what it cannot
rewrite): a name assigned in a lane block is *lane-local* (``a`` becomes ``a__0`` …) in
every later lane block of the same function, so per-lane scalars flow from block to
block; a lane-local name is never read outside lane blocks; a block never reads an
array element it stores (the store happens at the block's end).

Inside lane blocks ``a if c else b`` becomes ``lane_select(c, a, b)``
(fptmpc.engine.lane_select: one LLVM select, no branch that would split the block) and
``and``/``or`` become ``&``/``|``: both sides are always evaluated, so lane blocks hold
pure expressions only (no call whose skipped evaluation matters) on booleans where they
combine conditions.  The chosen value is the one the branch would give.
"""

from __future__ import annotations

import ast
import copy

__all__ = ["SELECT", "expand_lanes"]

#: the branch-free select (fptmpc.engine.lane_select) conditional expressions become
SELECT = "lane_select"


def _is_lane_block(node: ast.AST) -> bool:
    return (isinstance(node, ast.For) and isinstance(node.target, ast.Name)
            and node.target.id == "l" and isinstance(node.iter, ast.Call)
            and isinstance(node.iter.func, ast.Name) and node.iter.func.id == "range"
            and len(node.iter.args) == 1 and isinstance(node.iter.args[0], ast.Name)
            and node.iter.args[0].id == "L" and not node.orelse)


class _Lane(ast.NodeTransformer):
    """One lane's copy of an expression: ``l`` -> the lane's index, lane-local names
    renamed."""

    def __init__(self, lane: int, local: set[str]) -> None:
        self.lane = lane
        self.local = local

    def visit_IfExp(self, node: ast.IfExp) -> ast.AST:
        # a branch would split the block that SLP packs: a select of the two values
        self.generic_visit(node)
        call = ast.Call(func=ast.Name(SELECT, ast.Load()),
                        args=[node.test, node.body, node.orelse], keywords=[])
        return ast.copy_location(call, node)

    def visit_BoolOp(self, node: ast.BoolOp) -> ast.AST:
        # ``and``/``or`` of booleans short-circuit (branches): ``&``/``|`` of the two
        self.generic_visit(node)
        op = ast.BitAnd() if isinstance(node.op, ast.And) else ast.BitOr()
        out = node.values[0]
        for v in node.values[1:]:
            out = ast.BinOp(left=out, op=op, right=v)
        return ast.copy_location(out, node)

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id == "l":
            return ast.copy_location(ast.Constant(self.lane), node)
        if node.id in self.local:
            return ast.copy_location(ast.Name(f"{node.id}__{self.lane}", node.ctx), node)
        return node


def _names(target: ast.AST) -> list[str]:
    if isinstance(target, ast.Name):
        return [target.id]
    if isinstance(target, ast.Tuple) and all(isinstance(e, ast.Name) for e in target.elts):
        return [e.id for e in target.elts]
    return []


class _Expander(ast.NodeTransformer):
    def __init__(self, lanes: int) -> None:
        self.lanes = lanes
        self.local: set[str] = set()
        self.counter = 0

    def visit_FunctionDef(self, node: ast.FunctionDef) -> ast.AST:
        saved = self.local
        self.local = set()
        self.generic_visit(node)
        self.local = saved
        return node

    def visit_For(self, node: ast.For) -> ast.AST | list[ast.AST]:
        if not _is_lane_block(node):
            self.generic_visit(node)
            return node
        body: list[ast.stmt] = []
        stores: list[ast.stmt] = []
        for stmt in node.body:
            if isinstance(stmt, ast.AugAssign):
                target = stmt.target
                load = copy.deepcopy(target)
                load.ctx = ast.Load()
                stmt = ast.Assign(targets=[target],
                                  value=ast.BinOp(left=load, op=stmt.op, right=stmt.value))
            if not isinstance(stmt, ast.Assign) or len(stmt.targets) != 1:
                raise ValueError(f"lane block at line {node.lineno}: only single-target "
                                 f"assignments are allowed, got {ast.unparse(stmt)!r}")
            target = stmt.targets[0]
            names = _names(target)
            if isinstance(target, ast.Subscript):
                self.counter += 1
                tmp = f"_s{self.counter}"
                for lane in range(self.lanes):
                    value = _Lane(lane, self.local).visit(copy.deepcopy(stmt.value))
                    body.append(ast.Assign(targets=[ast.Name(f"{tmp}__{lane}", ast.Store())],
                                           value=value))
                    dest = _Lane(lane, self.local).visit(copy.deepcopy(target))
                    stores.append(ast.Assign(targets=[dest],
                                             value=ast.Name(f"{tmp}__{lane}", ast.Load())))
            elif names:
                for lane in range(self.lanes):
                    value = _Lane(lane, self.local).visit(copy.deepcopy(stmt.value))
                    dest = _Lane(lane, self.local | set(names)).visit(copy.deepcopy(target))
                    body.append(ast.Assign(targets=[dest], value=value))
                self.local |= set(names)
            else:
                raise ValueError(f"lane block at line {node.lineno}: cannot assign to "
                                 f"{ast.unparse(target)!r}")
        out = body + stores
        for s in out:
            ast.copy_location(s, node)
            ast.fix_missing_locations(s)
        return out or [ast.Pass()]


def expand_lanes(text: str, lanes: int) -> str:
    """The module source ``text`` with every lane block unrolled for ``lanes`` lanes
    (module docstring); raises ValueError for a lane block it cannot rewrite."""
    if lanes < 1:
        raise ValueError(f"lanes: must be >= 1, got {lanes}")
    tree = ast.parse(text)
    tree = _Expander(lanes).visit(tree)
    ast.fix_missing_locations(tree)
    return ast.unparse(tree) + "\n"
