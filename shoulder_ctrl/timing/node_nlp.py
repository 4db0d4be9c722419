"""An NLP assembled from small compiled per-node Functions, mapped over a grid.

A transcription such as multiple shooting is the same few expressions repeated at every node.
Expanding all of them into one SX graph and differentiating it twice (what ``nlpsol`` does by
default) costs seconds and a Hessian of millions of virtual-machine instructions. Here each
repeated piece is a :class:`Block`: one SX Function of its local variables z (a selection of
the NLP's x) and the NLP's parameters p, returning its share of the objective and its
constraint rows. Per block, three small Functions are derived in SX (values; gradient and
Jacobian; the Hessian of sigma f + lambda^T g in z), compiled to C through
:func:`~shoulder_ctrl.codegen.compiled_many` (cached on disk, keyed by their code), and ``map``-ped
over the block's repetitions. The NLP's f, g, grad f, Jacobian of g and the (upper triangle
of the) Hessian of the Lagrangian are then thin MX Functions: gather z from x, call the maps,
scatter (and, for the Hessian, sum) the nonzeros with constant sparse matrices. They are
given to IPOPT through ``nlpsol``'s ``grad_f``, ``jac_g`` and ``hess_lag`` options, so IPOPT
sees exactly the derivatives of the expanded formulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sps

from ..codegen import compiled_many


@dataclass(frozen=True)
class Block:
    """One repeated piece of an NLP.

    Attributes
    ----------
    fun : casadi.Function
        SX Function (z (nz,), p (np,) or zp (npar,)) -> (f (1,), g (m,)): objective share and
        constraint rows.
    var : ndarray of int, shape (R, nz)
        Indices into the NLP's x of z, per repetition (no index twice in one row).
    rows : ndarray of int, shape (R, m)
        Indices into the NLP's g of the block's rows, per repetition (every g row belongs to
        exactly one block repetition).
    par : ndarray of int, shape (R, npar), optional
        Indices into the NLP's p of the block's parameters zp, per repetition; None: every
        repetition takes the whole p. Parameters are not differentiated.
    """

    fun: ca.Function
    var: np.ndarray
    rows: np.ndarray
    par: np.ndarray | None = None


_DERIVED: dict[str, tuple] = {}   # serialized block Function -> its derived Functions (this process)


def _derived(fun: ca.Function):
    """The three compiled per-node Functions of one block Function (values; first; second order),
    with the sparsity of its constraint Jacobian and of its Hessian; memoised per process."""
    key = fun.serialize()
    if key not in _DERIVED:
        if len(_DERIVED) > 64:
            _DERIVED.clear()
        _DERIVED[key] = _derive(fun)
    return _DERIVED[key]


def _derive(fun: ca.Function):
    z = ca.SX.sym("z", fun.size1_in(0))
    p = ca.SX.sym("p", fun.size1_in(1))
    f, g = fun(z, p)
    sigma, lam = ca.SX.sym("sigma"), ca.SX.sym("lam", g.numel())
    name = fun.name()
    first = ca.Function(f"{name}_d1", [z, p], [ca.densify(ca.gradient(f, z)), ca.jacobian(g, z)])
    hess, _ = ca.hessian(sigma * f + ca.dot(lam, g), z)
    second = ca.Function(f"{name}_d2", [z, p, sigma, lam], [hess])
    values = ca.Function(f"{name}_d0", [z, p], [f, g])
    return (*compiled_many([values, first, second]), first.sparsity_out(1), hess.sparsity())


class NodeNLP:
    """f, g and their derivatives of an NLP made of :class:`Block` s, as MX Functions.

    Parameters
    ----------
    blocks : list of Block
    nx, ng, np_ : int
        Sizes of x, g and p.

    Attributes
    ----------
    nlp : dict
        ``{"x", "p", "f", "g"}`` MX expressions for ``nlpsol``.
    options : dict
        ``{"grad_f", "jac_g", "hess_lag"}`` Functions for ``nlpsol``'s options.
    """

    def __init__(self, blocks, nx: int, ng: int, np_: int):
        x, p = ca.MX.sym("x", nx), ca.MX.sym("p", np_)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
        acc = Assembly(nx, ng)
        for blk in blocks:
            R, nz = blk.var.shape
            m = blk.rows.shape[1]
            d0, d1, d2, sp_j, sp_h = _derived(blk.fun)
            Z = ca.reshape(x[blk.var.ravel().tolist()], nz, R)       # column r: z of repetition r
            P = p if blk.par is None else ca.reshape(p[blk.par.ravel().tolist()], blk.par.shape[1], R)
            F0, G0 = d0.map(R)(Z, P)
            GF, JG = d1.map(R)(Z, P)
            L = ca.reshape(lam_g[blk.rows.ravel().tolist()], m, R)
            H = d2.map(R)(Z, P, lam_f, L)
            acc.add(blk.var, blk.rows, F0, G0, GF, JG.nz[:], sp_j, H.nz[:], sp_h)
        f, g, grad, J, Hx = acc.assemble()
        self.nlp = {"x": x, "p": p, "f": f, "g": g}
        self.options = {"grad_f": ca.Function("nlp_grad_f", [x, p], [f, grad]),
                        "jac_g": ca.Function("nlp_jac_g", [x, p], [g, J]),
                        "hess_lag": ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [Hx]),
                        "calc_lam_p": False, "calc_lam_x": False, "no_nlp_grad": True}


class Assembly:
    """Sums per-block values and derivative nonzeros into an NLP's f, g, grad f, Jacobian and Hessian.

    Each :meth:`add` takes one block's mapped outputs over its R repetitions; :meth:`assemble` scatters
    and sums them into the global patterns with constant sparse matrices (:func:`_summing`).

    Parameters
    ----------
    nx, ng : int
        Sizes of x and g (every g row belongs to exactly one block repetition).
    """

    def __init__(self, nx: int, ng: int):
        self.nx, self.ng, self.f = nx, ng, 0
        self._g, self._g_rows, self._gf, self._gf_idx = [], [], [], []
        self._j, self._j_r, self._j_c, self._h, self._h_r, self._h_c = [], [], [], [], [], []

    def add(self, var, rows, F, G, GF, JV, sp_j, HV, sp_h) -> None:
        """One block: ``var`` (R, nz) and ``rows`` (R, m) its indices into x and g; ``F`` (1, R) and ``G``
        (m, R) its objective shares and constraint rows; ``GF`` (nz, R) its objective gradients; ``JV`` and
        ``HV`` the nonzeros (per repetition, column by column) of its Jacobian (sparsity ``sp_j``, m x nz)
        and of its Hessian of the Lagrangian (``sp_h``, nz x nz)."""
        self.f = self.f + ca.sum2(F)
        if rows.shape[1]:
            self._g.append(ca.vec(G))
            self._g_rows.append(rows.ravel())
            jr, jc = sp_j.get_triplet()
            self._j.append(ca.vec(JV))
            self._j_r.append(rows[:, jr].ravel())
            self._j_c.append(var[:, jc].ravel())
        self._gf.append(ca.vec(GF))
        self._gf_idx.append(var.ravel())
        hr, hc = sp_h.get_triplet()
        self._h.append(ca.vec(HV))
        self._h_r.append(var[:, hr].ravel())
        self._h_c.append(var[:, hc].ravel())

    def assemble(self):
        """``(f, g, grad_f, J, H)`` MX: H is the upper triangle of the Hessian of the Lagrangian."""
        nx, ng = self.nx, self.ng
        g = ca.vertcat(*self._g)[np.argsort(np.concatenate(self._g_rows)).tolist()]
        gi = np.concatenate(self._gf_idx)
        sp_G, A_G = _summing(gi, np.zeros_like(gi), nx, 1)
        grad = ca.densify(ca.MX(sp_G, ca.mtimes(A_G, ca.vertcat(*self._gf))))
        sp_J, A_J = _summing(np.concatenate(self._j_r), np.concatenate(self._j_c), ng, nx)
        J = ca.MX(sp_J, ca.mtimes(A_J, ca.vertcat(*self._j)))
        hr, hc = np.concatenate(self._h_r), np.concatenate(self._h_c)
        upper = hr <= hc                                   # the upper triangle in x's numbering
        sp_H, A_H = _summing(hr[upper], hc[upper], nx, nx)
        H = ca.MX(sp_H, ca.mtimes(A_H, ca.vertcat(*self._h)[np.nonzero(upper)[0].tolist()]))
        return self.f, g, grad, J, H


def _summing(rows, cols, nrow: int, ncol: int):
    """Sparsity of the (nrow, ncol) matrix with entries at (rows, cols), and the constant sparse
    matrix A (nnz, len(rows)) that sums the entries' values into its nonzeros (CCS order)."""
    rows, cols = np.asarray(rows, int), np.asarray(cols, int)
    key = cols * nrow + rows                                   # column-major position
    uniq, inverse = np.unique(key, return_inverse=True)
    sp = ca.Sparsity.triplet(nrow, ncol, (uniq % nrow).tolist(), (uniq // nrow).tolist())
    A = sps.csc_matrix((np.ones(len(key)), (inverse, np.arange(len(key)))), shape=(len(uniq), len(key)))
    return sp, ca.DM(ca.Sparsity(A.shape[0], A.shape[1], A.indptr.tolist(), A.indices.tolist()), A.data)
