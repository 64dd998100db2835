"""A user plant for the tutorial "Your own plant" (docs/tutorial_own_plant.rst).

A tank-like second-order plant of the class (1) with one input and one output:

    y_{k+2} = 0.5 y_{k+1} - 0.1 y_k + gain u_k + 0.1 tanh(u_k)

so that f(x_k, u_k) is the output two steps ahead (relative degree r = 2) and
df/du = gain + 0.1 (1 - tanh(u)^2) lies in (gain, gain + 0.1].
"""

from __future__ import annotations

import casadi as ca

from fsmc_sym import Plant


def make(Ts: float = 0.1, gain: float = 0.8) -> Plant:
    """The plant; ``Ts`` is unused (the model is given in discrete time)."""
    x = ca.SX.sym("x", 2)          # state layout of (1): [y_k, y_{k+1}]
    u = ca.SX.sym("u", 1)
    f = 0.5 * x[1] - 0.1 * x[0] + gain * u[0] + 0.1 * ca.tanh(u[0])
    return Plant.from_expressions(
        "my_plant", [2], x, u, f, description="tutorial plant, df/du in (gain, gain + 0.1]",
        options={"gain": gain}, output_names=("h",), output_units=("m",),
        input_names=("q",), input_units=("m^3/s",))
