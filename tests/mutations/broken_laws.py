"""Deliberately broken laws, to show that the physics tests can fail (a pytest plugin; not
collected by the test run). Each ``BROKEN`` value breaks one thing the way a real bug would:

    BROKEN=bias    2 % gravity-compensation error        -> test_bias_is_gravity_at_rest fails
    BROKEN=twist   angular Jacobian in the local frame   -> the twist / Jacobian tests fail
    BROKEN=lambda  inertia without armature (M and Li)   -> test_lambda_inv_is_the_apparent_... fails
    BROKEN=law     the full Lambda form runs decoupled   -> test_critically_damped_step[vicesbook] fails

Run, from the repository root:
    BROKEN=lambda PYTHONPATH=tests/mutations python -m pytest -p broken_laws tests/test_state.py
"""
import os
import dataclasses
import numpy as np
import mujoco
from vicesbook.control import state as st, operational as op

which = os.environ.get("BROKEN")
_read = st.StateReader.read

def read(self, data):
    s = _read(self, data)
    if which == "bias":  # a 2 % gravity-compensation error
        return dataclasses.replace(s, bias=0.98 * s.bias)
    if which == "twist":  # angular Jacobian rows in the site's local frame
        R = data.site_xmat[self._site].reshape(3, 3)
        jac = s.jac_world.copy(); jac[3:] = R.T @ jac[3:]
        return dataclasses.replace(s, jac_world=jac, ee_twist_world=jac @ s.qdot)
    if which == "lambda":  # inertia without the armature, consistently in M and Lambda^-1
        M = s.mass_matrix - np.diag(self._model.dof_armature[self._dofs])
        return dataclasses.replace(s, mass_matrix=M,
                                   lambda_inv=s.jac_world @ np.linalg.solve(M, s.jac_world.T))
    return s

st.StateReader.read = read
if which == "law":  # the full form secretly runs the decoupled law
    _impedance = op.ee_impedance
    def ee_impedance(state, pos_goal, quat_goal, kp, kd, posture=None, lambda_form="full", jdot=False):
        form = "decoupled" if lambda_form == "full" else lambda_form
        return _impedance(state, pos_goal, quat_goal, kp, kd, posture, form, False)
    op.ee_impedance = ee_impedance
