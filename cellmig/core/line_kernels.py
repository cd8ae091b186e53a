"""The assembler's path for 1D meshes: interpolation, residual and Jacobian as plain GEMMs
with cell-independent reference tables.

On an interval every basis gradient is the reference one times the cell's 1/J, and every
factor of a g-block is a number per point, so the d ≥ 2 machinery (per-cell gradient
tables, batched matmuls over cells, factored blocks kept apart) costs far more Python and
numpy overhead than arithmetic at the 10²–10⁴ unknowns of a strip. Here, per field with
nb basis functions at nq points, B = [φ_qb ; ∂φ_qb/∂ξ] (2·nq × nb) is tabulated once, and

    values, ∂/∂ξ at the points    U[dofs] (nc·K × nb) @ Bᵀ                 one GEMM per group of
                                  fields with the same element (K: their components)
    residual                      [w f0 | w J⁻¹ f1] (nc·K × 2nq) @ B        one GEMM per group,
                                  then one bincount over all fields
    Jacobian                      G (nc·Σkl × 4nq) @ T (4nq × na·nb)        one GEMM per pair of
                                  elements: T_(qαβ)(ij) = B_a[αq, i] B_b[βq, j], G the weighted
                                  g0, J⁻¹ g1, J⁻¹ g2, J⁻² g3 of all field pairs with those elements

The COO entries of a Jacobian are ordered as the GEMM writes them (per pair of elements:
cell, field pair, components k, l, then test and trial basis i, j), so the values go to
setValuesCOO without a copy. Terms see the same QuadState and return the same
Contribution as on any mesh (plugins unchanged); the numbers agree with the general path to
round-off (tests/test_assembly_cache.py).
"""
from __future__ import annotations

import numpy as np

from .terms import Factored, is_compact


def _part_kl(block: str, kind: str, s, a, b):
    """One part of a Factored block (docs in cellmig.core.terms.Factored) as its (…, k, l)
    coefficient when d = 1: outer and swap are the same product, kron is a_kl b_00."""
    if kind == "kron":
        v = a * b[..., 0, 0, None, None]
    elif block == "g1":
        v = a[..., :, None] * b[..., None, :, 0]
    elif block == "g2":
        v = a[..., :, 0, None] * b[..., None, :]
    else:
        v = a[..., :, 0, None] * b[..., None, :, 0]
    return v if s is None else v * s[..., None, None]


def _pair_view(block: str, arr, nk: int):
    """A g-block as its (…, k, l) coefficient (d = 1: the gradient axes have length 1)."""
    if isinstance(arr, Factored):
        total = None if arr.rest is None else _pair_view(block, arr.rest, nk)
        for kind, s, a, b in arr.parts:
            v = _part_kl(block, kind, s, a, b)
            total = v if total is None else total + v
        return total
    if is_compact(block, arr):
        s = arr if block == "g0" else arr[..., 0, 0]
        s = s[..., None, None]
        return s if nk == 1 else s * np.eye(nk)
    if block == "g0":
        return arr
    if block == "g1":
        return arr[..., 0]
    if block == "g2":
        return arr[..., 0, :]
    return arr[..., 0, :, 0]


def _scalar_view(block: str, arr):
    """_pair_view for one component on both sides: the (…) coefficient."""
    if isinstance(arr, Factored):
        total = None if arr.rest is None else _scalar_view(block, arr.rest)
        for kind, s, a, b in arr.parts:
            if block == "g1" and kind != "kron":
                v = a[..., 0] * b[..., 0, 0]
            elif block == "g2":
                v = a[..., 0, 0] * b[..., 0]
            else:                                   # g3: outer, swap and kron alike
                v = a[..., 0, 0] * b[..., 0, 0]
            if s is not None:
                v = v * s
            total = v if total is None else total + v
        return total
    if is_compact(block, arr):
        return arr if block == "g0" else arr[..., 0, 0]
    if block == "g0":
        return arr[..., 0, 0]
    if block == "g3":
        return arr[..., 0, 0, 0, 0]
    return arr[..., 0, 0, 0]


#: the (test α, trial β) slot of each block in G: 0 = value, 1 = derivative
_SLOT = {"g0": (0, 0), "g1": (0, 1), "g2": (1, 0), "g3": (1, 1)}


class LineRule:
    """The reference tables of one quadrature rule on an interval mesh."""

    def __init__(self, layout, rule, Jinv):
        q = rule.quad
        self.nq = len(q.weights)
        self.nc = rule.wdet.shape[0]
        self.jinv = Jinv[:, 0, 0].copy()                                      # (nc,)
        w = rule.wdet
        wj = w * self.jinv[:, None]
        self.w = {0: w, 1: wj}                                              # (nc, nq)
        self.wg = {0: w, 1: wj, 2: wj * self.jinv[:, None]}
        self.B, self.BT, self.phiT = {}, {}, {}
        for f in layout.fields:
            phi, dref = layout.elements[f.name].tabulate(q.points)
            B = np.concatenate([phi, dref[:, :, 0]], axis=0)                 # (2nq, nb)
            self.B[f.name] = B
            self.BT[f.name] = np.ascontiguousarray(B.T)
            self.phiT[f.name] = np.ascontiguousarray(phi.T)
        self.jinv3 = self.jinv[:, None, None]
        self.T: dict = {}
        self.G: dict = {}
        self.H: dict = {}
        self.field_buffers = {}       # the residual's fields, with rates and without (LineKernels.fields_into)
        self.residual_plan = None     # the residual's loads and blocks (LineKernels.residual_values)

    def loads(self, gi: int, rows, K: int):
        """The load array H (nc, K, 2, nq) of field group gi (reused from call to call; laid
        out as the GEMM reads it, (c, k) rows of (α, q)), its weights W (nc, 1, 2, nq), and per
        field its target: the (c, q) slot of a one-component field, else the (c, q, k) view,
        for α = 0 (f0) and 1 (f1)."""
        if gi not in self.H:
            H = np.zeros((self.nc, K, 2, self.nq))
            views = {name: tuple(H[:, r0, al] if k == 1 else H[:, r0:r0 + k, al].transpose(0, 2, 1) for al in (0, 1))
                     for name, r0, k in rows}
            W = np.stack([self.w[0], self.w[1]], axis=1)[:, None]
            self.H[gi] = (H, W, views)
        return self.H[gi]

    def coefficients(self, gi: int, slots, S: int):
        """The coefficient array G (S, 4, nc, nq) of Jacobian group gi (reused; each slot
        (k, l, αβ) contiguous), and per field pair and block its target with the weight it
        takes: the (c, q) slot when both fields have one component, else the (c, q, k, l) view."""
        if gi not in self.G:
            nc, nq = self.nc, self.nq
            G = np.zeros((S, 4, nc, nq))
            targets = {}
            for pair, s0, nk, nl in slots:
                tv = {}
                for blk, (al, be) in _SLOT.items():
                    ab, wt = 2 * al + be, self.wg[al + be]
                    if nk == nl == 1:
                        tv[blk] = (G[s0, ab], wt, True)
                    else:
                        tv[blk] = (G[s0:s0 + nk * nl, ab].reshape(nk, nl, nc, nq).transpose(2, 3, 0, 1),
                                   wt[:, :, None, None], False)
                targets[pair] = tv
            self.G[gi] = (G, targets)
        return self.G[gi]

    def pair_table(self, a: str, b: str, key) -> np.ndarray:
        """T (4nq, na·nb) of the elements of fields a and b (cached per pair of elements)."""
        if key not in self.T:
            Ba = self.B[a].reshape(2, self.nq, -1)
            Bb = self.B[b].reshape(2, self.nq, -1)
            self.T[key] = np.einsum("aqi,bqj->qaibj", Ba, Bb).transpose(0, 1, 3, 2, 4).reshape(
                4 * self.nq, Ba.shape[2] * Bb.shape[2]).copy()
        return self.T[key]


class LineKernels:
    """State, residual and Jacobian of an Assembler on a 1D mesh (see the module docstring)."""

    def __init__(self, asm, Jinv):
        lay = asm.layout
        self.asm, self.layout = asm, lay
        nc = asm.nc
        self.ncomp = {f.name: f.ncomp for f in lay.fields}
        # fields with the same element share their gathers and GEMMs: per group its fields
        # [(name, first row, k)], K rows per cell, and its dofs (nc·K, nb): row (cell, field
        # component), the basis along the row
        byel: dict = {}
        for f in lay.fields:
            byel.setdefault(lay.elements[f.name], []).append(f)
        self.fgroups = []
        for el, fs in byel.items():
            rows, K, dofs = [], 0, []
            for f in fs:
                rows.append((f.name, K, f.ncomp))
                K += f.ncomp
                d = lay.cell_dofs[f.name].astype(np.intp)
                dofs.append(d.reshape(nc, el.nbasis, f.ncomp).transpose(0, 2, 1))
            D = np.ascontiguousarray(np.concatenate(dofs, axis=1).reshape(nc * K, el.nbasis))   # (a rank may have no cells)
            self.fgroups.append((fs[0].name, rows, K, D))
        self._R = None              # residual_buffer()
        self.rdofs = (np.concatenate([D.ravel() for _, _, _, D in self.fgroups]) if self.fgroups
                      else np.zeros(0, np.intp))
        self.rules = {id(rule): LineRule(lay, rule, Jinv) for rule, _ in asm.groups}
        if id(asm.main) not in self.rules:
            self.rules[id(asm.main)] = LineRule(lay, asm.main, Jinv)
        # the Jacobian's groups: field pairs with the same pair of elements share one GEMM
        groups: dict = {}
        for a, b in asm.pairs:
            key = (lay.elements[a], lay.elements[b])
            groups.setdefault(key, []).append((a, b))
        self.jgroups = []           # (key, a0, b0, [(pair, slot, nk, nl)], S, na, nb, offset, size)
        self.coo = []
        off = 0
        for key, pairs in groups.items():
            a0, b0 = pairs[0]
            na, nb = lay.elements[a0].nbasis, lay.elements[b0].nbasis
            slots, S = [], 0
            for a, b in pairs:
                slots.append(((a, b), S, self.ncomp[a], self.ncomp[b]))
                S += self.ncomp[a] * self.ncomp[b]
            size = nc * S * na * nb
            self.jgroups.append((key, a0, b0, slots, S, na, nb, off, size))
            off += size
            # this group's COO entries in the GEMM's order (c, slot (k, l), i, j): the row is
            # the test dof (c, i, k), the column the trial dof (c, j, l)
            R = np.empty((nc, S, na, nb), dtype=np.int64)
            C = np.empty((nc, S, na, nb), dtype=np.int64)
            for (a, b), s0, nk, nl in slots:
                ra = lay.cell_dofs[a].reshape(nc, na, nk).transpose(0, 2, 1)[:, :, None, :, None]
                cb = lay.cell_dofs[b].reshape(nc, nb, nl).transpose(0, 2, 1)[:, None, :, None, :]
                shape = (nc, nk, nl, na, nb)
                R[:, s0:s0 + nk * nl] = np.broadcast_to(ra, shape).reshape(nc, nk * nl, na, nb)
                C[:, s0:s0 + nk * nl] = np.broadcast_to(cb, shape).reshape(nc, nk * nl, na, nb)
            self.coo.append((R.ravel(), C.ravel()))
        self.nvals = off

    # -- sparsity --------------------------------------------------------------------------
    def coo_pattern(self):
        if not self.coo:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate([r for r, _ in self.coo]), np.concatenate([c for _, c in self.coo])

    def pair_views(self, vals: np.ndarray) -> dict:
        """Each pair's element matrices (nc, na, nk, nb, nl) as views into vals (for facets)."""
        out = {}
        nc = self.asm.nc
        for key, a0, b0, slots, S, na, nb, off, size in self.jgroups:
            V = vals[off:off + size].reshape(nc, S, na, nb)
            for pair, s0, nk, nl in slots:
                out[pair] = V[:, s0:s0 + nk * nl].reshape(nc, nk, nl, na, nb).transpose(0, 3, 1, 4, 2)
        return out

    # -- interpolation ---------------------------------------------------------------------
    def fields_at(self, rule, U, Udot):
        """Values, reference gradients and rates of every field at the points of `rule`, in
        arrays of their own (a state that may be kept: outputs, the Jacobian, diagnostics)."""
        lr = self.rules[id(rule)]
        return self._interpolate(lr, U, Udot, self._field_buffers(lr, Udot is not None))

    def fields_into(self, rule, U, Udot):
        """fields_at for a residual: the same numbers, written into buffers kept per rule, and
        the same dicts of views into them each call (the views, reshapes and dicts were a
        third of fields_at on a small strip). They hold until the next call: the residual
        uses them at once, and everything that keeps a state (outputs, the Jacobian, the
        diagnostics) asks fields_at for its own arrays."""
        lr = self.rules[id(rule)]
        kind = Udot is not None                 # with rates or without (a steady residual)
        bufs = lr.field_buffers.get(kind)
        if bufs is None:
            bufs = lr.field_buffers[kind] = self._field_buffers(lr, kind)
        return self._interpolate(lr, U, Udot, bufs)

    def _interpolate(self, lr, U, Udot, bufs):
        """Fill the buffers of _field_buffers (one GEMM per field group for values and ∂/∂ξ,
        one for rates) and return their views; without Udot, zero rates."""
        groups, (vals, grads, rates) = bufs
        for (name0, rows, K, D), (V, dV, Vd) in zip(self.fgroups, groups):
            np.matmul(U[D], lr.BT[name0], out=V)
            np.multiply(V.reshape(lr.nc, K, 2, lr.nq)[:, :, 1, :], lr.jinv3, out=dV)
            if Vd is not None:
                np.matmul(Udot[D], lr.phiT[name0], out=Vd)
        if rates is None:
            rates = {name: np.zeros((lr.nc, lr.nq, k)) for _, rows, _, _ in self.fgroups for name, _, k in rows}
        return vals, grads, rates

    def _field_buffers(self, lr, with_rates: bool):
        nc, nq = lr.nc, lr.nq
        groups, vals, grads, rates = [], {}, {}, ({} if with_rates else None)
        for name0, rows, K, D in self.fgroups:
            V = np.empty((nc * K, 2 * nq))
            dV = np.empty((nc, K, nq))
            Vd = np.empty((nc * K, nq)) if with_rates else None
            groups.append((V, dV, Vd))
            V4 = V.reshape(nc, K, 2, nq)
            for name, r0, k in rows:
                vals[name] = V4[:, r0:r0 + k, 0, :].transpose(0, 2, 1)
                grads[name] = dV[:, r0:r0 + k, :].transpose(0, 2, 1)[..., None]
                if with_rates:
                    rates[name] = Vd.reshape(nc, K, nq)[:, r0:r0 + k].transpose(0, 2, 1)
        return groups, (vals, grads, rates)

    # -- residual --------------------------------------------------------------------------
    def residual_values(self, rule, f0: dict, f1: dict, R: np.ndarray, first: bool) -> None:
        """Add (first: write) the element vectors of the summed f0/f1 (field → list of arrays)
        of one rule into R, the concatenated (nc·K, nb) blocks of the field groups (R is
        residual_buffer(): its blocks' views are made once, in the plan)."""
        lr = self.rules[id(rule)]
        plan = lr.residual_plan
        if plan is None or plan[0] is not R:
            plan = lr.residual_plan = self._residual_plan(lr, R)
        for H, W, Hc, B, Rg, fields in plan[1]:
            for name, v0, v1 in fields:
                a0, a1 = f0.get(name), f1.get(name)
                # every slot written (a field without f0 or f1 gets zeros): no fill first
                if a0 is not None:
                    _sum_into(v0, a0)
                else:
                    v0[...] = 0.0
                if a1 is not None:
                    _sum_into(v1, a1)
                else:
                    v1[...] = 0.0
            H *= W
            if first:
                np.matmul(Hc, B, out=Rg)
            else:
                Rg += Hc @ B

    def residual_buffer(self) -> np.ndarray:
        """The element vectors' array R of residual_values, kept: the residual scatters it
        at once (a new one each call made every plan's views anew)."""
        if self._R is None:
            self._R = np.empty(self.rdofs.size)
        return self._R

    def _residual_plan(self, lr, R):
        """Per field group: its loads H and weights W, H as the GEMM's rows, the group's table
        B and block of R, and per field its two load slots."""
        nc, nq = lr.nc, lr.nq
        groups, off = [], 0
        for gi, (name0, rows, K, D) in enumerate(self.fgroups):
            Rg = R[off:off + D.size].reshape(D.shape)
            off += D.size
            H, W, views = lr.loads(gi, rows, K)
            # each slot shaped as a term's f0 (c, q, k) and f1 (c, q, k, 1): the sums go in as they are
            fields = []
            for name, r0, k in rows:
                v0, v1 = views[name]
                fields.append((name, v0[..., None] if k == 1 else v0, v1[..., None, None] if k == 1 else v1[..., None]))
            groups.append((H, W, H.reshape(nc * K, 2 * nq), lr.B[name0], Rg, fields))
        return R, groups

    def scatter(self, R: np.ndarray, nlocal: int) -> np.ndarray:
        return np.bincount(self.rdofs, weights=R, minlength=nlocal)

    # -- Jacobian --------------------------------------------------------------------------
    def jacobian_values(self, rule, blocks: dict, vals: np.ndarray, written: set) -> None:
        """Add the element matrices of one rule's blocks {(a, b): {block: [arrays]}} (the rate
        blocks already scaled by the shift) into vals."""
        lr = self.rules[id(rule)]
        nc, nq = lr.nc, lr.nq
        for gi, (key, a0, b0, slots, S, na, nb, off, size) in enumerate(self.jgroups):
            if not any(pair in blocks for pair, _, _, _ in slots):
                continue
            G, targets = lr.coefficients(gi, slots, S)
            G.fill(0.0)
            for pair, s0, nk, nl in slots:
                bl = blocks.get(pair)
                if not bl:
                    continue
                tv = targets[pair]
                for blk, arrs in bl.items():
                    target, wt, scalar = tv[blk]
                    view = _scalar_view if scalar else (lambda b, x: _pair_view(b, x, nk))
                    target[...] = view(blk, arrs[0])
                    for arr in arrs[1:]:
                        target += view(blk, arr)
                    target *= wt
            T = lr.pair_table(a0, b0, key)
            out = vals[off:off + size].reshape(nc * S, na * nb)
            Gc = G.transpose(2, 0, 3, 1).reshape(nc * S, 4 * nq)          # (c, slot) rows: a copy
            if key in written:
                out += Gc @ T
            else:
                np.matmul(Gc, T, out=out)
                written.add(key)

def _sum_into(target, arrs):
    """target[...] = Σ arrs, the first two added straight into target (no temporary of the
    sum, no copy of it)."""
    if len(arrs) == 1:
        target[...] = arrs[0]
        return
    np.add(arrs[0], arrs[1], out=target)
    for a in arrs[2:]:
        target += a
