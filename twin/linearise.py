"""Linearise the MuJoCo model about upright by finite differences (mujoco.mjd_transitionFD).

The twin integrates with semi-implicit Euler, whose velocity update is v' = v + h a(q, v, u);
so the acceleration rows of the continuous-time A and B follow exactly from the discrete
Jacobians: da/dq = (dv'/dq)/h, da/dv = (dv'/dv - I)/h, da/du = (dv'/du)/h.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from controller.params import Params
from twin.model import CART, ROD, build_model


def mujoco_linearisation(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the twin about upright at rest, in the state order (X, X_dot, theta,
    theta_dot), with the slide's dry friction removed (it has no linearisation)."""
    model = build_model(params.replace(cart_friction=0.0))
    if model.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
        raise ValueError("mujoco_linearisation assumes the Euler integrator")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    nv, h = model.nv, model.opt.timestep
    Ad = np.zeros((2 * nv, 2 * nv))
    Bd = np.zeros((2 * nv, model.nu))
    mujoco.mjd_transitionFD(model, data, 1e-6, True, Ad, Bd, None, None)
    acc_q = Ad[nv:, :nv] / h
    acc_v = (Ad[nv:, nv:] - np.eye(nv)) / h
    acc_u = Bd[nv:] / h
    A = np.zeros((4, 4))
    B = np.zeros((4, 1))
    rows = {CART: 1, ROD: 3}  # state row of each dof's acceleration
    cols_q = {CART: 0, ROD: 2}
    cols_v = {CART: 1, ROD: 3}
    A[0, 1] = A[2, 3] = 1.0
    for i, r in rows.items():
        for j in (CART, ROD):
            A[r, cols_q[j]] = acc_q[i, j]
            A[r, cols_v[j]] = acc_v[i, j]
        B[r, 0] = acc_u[i, 0]
    assert math.isfinite(A.sum() + B.sum())
    return A, B
