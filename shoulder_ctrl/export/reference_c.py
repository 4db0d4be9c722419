"""The C of an exported reference: its tables and ``ref_eval`` (see :mod:`.reference` for the kinds).

:func:`reference_code` returns (tables, functions) for the step source's ``${ref_tables}`` and
``${ref_eval}``; it computes nothing. Piecewise polynomials are evaluated by ``ppoly_eval`` in the
layout of ``scipy.interpolate.PPoly`` (interval i holds breaks[i] <= x < breaks[i + 1], the last one
closed; Horner's rule with the first and second derivatives), so a C evaluation and the Python one
differ by rounding only.
"""

from __future__ import annotations

from string import Template

import numpy as np

_PPOLY = r'''/* value, first and second derivative of a piecewise polynomial at x clipped to [brk[0], brk[n]]
 * (scipy PPoly layout: on interval i, brk[i] <= x < brk[i + 1] (the last one closed), column j is
 * sum_m coef[(m * n + i) * ncol + j] (x - brk[i])^(order - 1 - m)) */
static void ppoly_eval(const double *brk, size_t n, const double *coef, int order, int ncol, double x,
                       double *v, double *d1, double *d2) {
    size_t lo = 0, hi = n + 1, mid, i;
    double dx;
    int m, j;
    x = fmin(fmax(x, brk[0]), brk[n]);
    while (lo < hi) {                      /* number of breaks <= x */
        mid = (lo + hi) / 2;
        if (brk[mid] <= x) lo = mid + 1; else hi = mid;
    }
    i = lo == 0 ? 0 : lo - 1;
    if (i > n - 1) i = n - 1;
    dx = x - brk[i];
    for (j = 0; j < ncol; j++) {
        double p = 0.0, dp = 0.0, ddp = 0.0;
        for (m = 0; m < order; m++) {
            ddp = ddp * dx + 2.0 * dp;
            dp = dp * dx + p;
            p = p * dx + coef[((size_t)m * n + i) * (size_t)ncol + (size_t)j];
        }
        v[j] = p;
        d1[j] = dp;
        d2[j] = ddp;
    }
}
'''

_PATH_EXPRESSION = Template(r'''/* the path's geometry psi(s), dpsi/ds, d2psi/ds2 (expression path: ${P}_cg_path) */
static void path_eval(${P}_ctx *c, double s, double p[9]) {
    c->arg[0] = &s;
    c->res[0] = p; c->res[1] = p + 3; c->res[2] = p + 6;
    CALL(${P}_cg_path, c);
}
''')

_PATH_WAYPOINTS = Template(r'''/* the path's geometry psi(s), dpsi/ds, d2psi/ds2 (waypoint path: the rotation-vector spline r(s),
 * then psi = zyx(R_ref exp([r])) and its derivatives by ${P}_cg_path, plus the whole-turn offset) */
static void path_eval(${P}_ctx *c, double s, double p[9]) {
    double r[3], dr[3], ddr[3];
    int j;
    ppoly_eval(GEO_BREAKS, GEO_N, GEO_COEF, 4, 3, fmin(fmax(s, 0.0), 1.0), r, dr, ddr);
    c->arg[0] = r; c->arg[1] = dr; c->arg[2] = ddr;
    c->res[0] = p; c->res[1] = p + 3; c->res[2] = p + 6;
    CALL(${P}_cg_path, c);
    for (j = 0; j < 3; j++) p[j] += GEO_OFFSET[j];
}
''')

_REF_SPLINE = Template(r'''/* planned path trajectory: s(t) a piecewise polynomial of order LAW_ORDER (LAW_N intervals), psi(s)
 * from path_eval; t clipped to [0, DURATION]; after the end the final posture is held at rest */
static void ref_eval(${P}_ctx *c, double t, double r[9]) {
    double tc = fmin(fmax(t, 0.0), ${P_UP}_DURATION), s, sd, u, p[9];
    int j;
    ppoly_eval(LAW_BREAKS, LAW_N, LAW_COEF, LAW_ORDER, 1, tc, &s, &sd, &u);
    s = fmin(fmax(s, 0.0), 1.0);
    path_eval(c, s, p);
    for (j = 0; j < 3; j++) {
        r[j] = p[j];
        r[3 + j] = p[3 + j] * sd;
        r[6 + j] = p[3 + j] * u + p[6 + j] * (sd * sd);
        if (t > ${P_UP}_DURATION) r[3 + j] = r[6 + j] = 0.0;
    }
}
''')

_REF_POLY = Template(r'''/* planned trajectory psi(t): a piecewise polynomial per coordinate of order LAW_ORDER (LAW_N
 * intervals); t clipped to [0, DURATION]; after the end the final posture is held at rest */
static void ref_eval(${P}_ctx *c, double t, double r[9]) {
    double tc = fmin(fmax(t, 0.0), ${P_UP}_DURATION);
    int j;
    (void)c;
    ppoly_eval(LAW_BREAKS, LAW_N, LAW_COEF, LAW_ORDER, 3, tc, r, r + 3, r + 6);
    for (j = 0; j < 3; j++)
        if (t > ${P_UP}_DURATION) r[3 + j] = r[6 + j] = 0.0;
}
''')


def _ppoly_tables(prefix: str, breaks, coefficients) -> list[str]:
    from .c_sources import _array
    c = np.asarray(coefficients, float)
    return [f"#define {prefix}_N {len(breaks) - 1}", f"#define {prefix}_ORDER {c.shape[0]}",
            _array(f"{prefix}_BREAKS", breaks), _array(f"{prefix}_COEF", c)]


def reference_code(spec, common: dict) -> tuple[str, str]:
    """(tables, functions) of ``spec``'s reference (a :class:`~.exporter.CSpec` with ``reference``).

    ``common`` holds the template names ``P`` and ``P_UP``. The functions define ``ref_eval(ctx, t,
    r[9])`` (and for a path its ``path_eval``), which the step source calls.
    """
    from .c_sources import _REF_EXPRESSION, _REF_PATH, _array
    ref = spec.reference
    if spec.ref_kind == "expression":
        return "", _REF_EXPRESSION.substitute(common)
    tables, funcs = [], []
    uses_ppoly = spec.ref_kind in ("path_spline", "poly") or ref.geometry == "waypoints"
    if uses_ppoly:
        funcs.append(_PPOLY)
    if ref.geometry == "waypoints":
        tables += _ppoly_tables("GEO", ref.geo_breaks, ref.geo_coefficients)
        tables.append(_array("GEO_OFFSET", ref.geo_offset))
        funcs.append(_PATH_WAYPOINTS.substitute(common))
    elif ref.geometry == "expression":
        funcs.append(_PATH_EXPRESSION.substitute(common))
    if spec.ref_kind == "path":
        tables += [f"#define N_KNOTS {len(spec.t_knots)}", _array("T_KNOTS", spec.t_knots),
                   _array("S_KNOTS", spec.s), _array("SDOT", spec.sdot), _array("SDDOT", spec.sddot)]
        funcs.append(_REF_PATH.substitute(common))
    elif spec.ref_kind == "path_spline":
        tables += _ppoly_tables("LAW", ref.law_breaks, ref.law_coefficients)
        funcs.append(_REF_SPLINE.substitute(common))
    elif spec.ref_kind == "poly":
        tables += _ppoly_tables("LAW", ref.law_breaks, ref.law_coefficients)
        funcs.append(_REF_POLY.substitute(common))
    else:
        raise ValueError(f"reference_code: kind {spec.ref_kind!r}")
    return "\n".join(tables), "\n".join(funcs)
