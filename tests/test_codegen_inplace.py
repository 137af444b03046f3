"""codegen.InPlaceCall: a CasADi Function evaluated on NumPy arrays in place."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mpfc.ocp.codegen import InPlaceCall


def _fn() -> ca.Function:
    x, p = ca.MX.sym("x", 3), ca.MX.sym("p")
    return ca.Function("f", [x, p], [ca.sin(x) * p, ca.sumsqr(x)], ["x", "p"], ["y", "s"])


def test_an_in_place_call_equals_a_normal_call_and_rereads_its_inputs():
    f = _fn()
    call = InPlaceCall(f)
    for x, p in ((np.array([0.1, -2.0, 3.0]), 2.5), (np.array([1.0, 0.0, -1.0]), -1.0)):
        call.args[0][:] = x  # the bound array is read at each call
        call.args[1][0] = p
        call.call()
        y, s = f(x, p)
        np.testing.assert_array_equal(call.res[0], np.asarray(y).ravel())
        assert call.res[1][0] == float(s)


def test_shared_arrays_chain_two_functions():
    f = _fn()
    y = ca.MX.sym("y", 3)
    g = ca.Function("g", [y], [2 * y])
    first = InPlaceCall(f)
    second = InPlaceCall(g, args=[first.res[0]])  # f's output is g's input: no copy
    first.args[0][:] = [0.5, 1.0, 1.5]
    first.args[1][0] = 1.0
    first.call()
    second.call()
    np.testing.assert_array_equal(second.res[0], 2 * np.sin([0.5, 1.0, 1.5]))


def test_a_wrong_array_is_refused_naming_the_input():
    with pytest.raises(ValueError, match="f: input 0 needs a contiguous float array of 3"):
        InPlaceCall(_fn(), args=[np.zeros(2), None])
    with pytest.raises(ValueError, match="f: output 1 needs a contiguous float array of 1"):
        InPlaceCall(_fn(), res=[None, np.zeros(1, dtype=np.float32)])
