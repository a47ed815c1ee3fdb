"""dvr_mi.splitting: one cell's emission-absorption integral, split at turning points and control
points, against float64 quadrature of the same cubic and transfer function."""
import numpy as np
import mitsuba as mi

from dvr_mi.knots import KnotFunction
from dvr_mi.splitting import KnotTable, integrate_cell, panel_depth_for
from dvr_mi.transfer_function import control_points, parse_inline

#: A narrow band and a tent: knots the cubics cross, some twice on one ray.
TF = "0 0 0 0 0; 0.45 0.2 0.4 0.9 0; 0.5 1 0.8 0.3 30; 0.55 0.9 0.3 0.1 0; 0.8 0.5 0.5 0.5 0; 0.9 1 1 1 4; 1 0 0 0 0"


def reference(a, tf, l, n=200001):
    """(tau, C rgb) of the cubic a over u in [0, 1] (length l), float64 midpoint sums on n points."""
    u = (np.arange(n) + 0.5) / n
    s = a[0] + u * (a[1] + u * (a[2] + u * a[3]))
    rgb, sigma = tf.evaluate(s)
    dt = l / n
    tau = np.cumsum(sigma * dt)
    T = np.exp(-(tau - sigma * dt / 2))
    C = (rgb * (sigma * T * dt)[:, None]).sum(0)
    return tau[-1], C


def test_one_cell_matches_float64_quadrature():
    tf = parse_inline(TF)
    x, values = control_points(tf)
    table = KnotTable(KnotFunction(x, mi.Float(values.astype(np.float32).ravel()), 4))
    rng = np.random.default_rng(3)
    # cubics through the band: values in [0.3, 1], some turning inside the cell
    A = rng.uniform(-1, 1, (64, 4)) * [0.2, 1.0, 1.5, 1.0] + [0.6, 0, 0, 0]
    l = 0.7
    tau, C = integrate_cell(table, [mi.Float(A[:, i]) for i in range(4)], mi.Float(l), mi.Float(1.0),
                            panel_depth_for(1e-6), mi.Bool(True))
    tau = np.array(tau, np.float64)
    C = np.stack([np.array(c, np.float64) for c in C], 1)
    for i in range(len(A)):
        t_ref, C_ref = reference(A[i], tf, l)
        assert abs(tau[i] - t_ref) <= 1e-5 * max(t_ref, 1.0), (i, tau[i], t_ref)
        assert np.max(np.abs(C[i] - C_ref)) <= 2e-5, (i, C[i], C_ref)
