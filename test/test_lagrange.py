"""Lagrange/Hamilton derivation against Meirovitch's worked examples, equilibria, linearization,
parsing safety and config errors."""
from __future__ import annotations


import numpy as np
import pytest
import sympy
from sympy import cos, sin

from structctl_ros.commands.model_equations import format_equations
from structctl_ros.core.errors import ConfigError, ModelError
from structctl_ros.core.lagrange import (
    derive_equations, find_equilibria, hamilton_equations, lagrangian_from_dict, linearize,
    load_lagrangian, parse_expression,
)

from _paths import REPO

CONFIG = REPO / "config"


def load(name):
    return load_lagrangian(CONFIG / f"{name}.yaml")


def syms(model, *names):
    return [model.symbols[n] for n in names]


def assert_same(derived, book):
    assert sympy.simplify(sympy.expand_trig(sympy.expand(derived - book))) == 0, (derived, book)


# ----------------------------------------------------------------------------- book equations
def test_simple_pendulum_ex_1_2():
    model = load("pendulum")
    eom = derive_equations(model)
    m, L, g, th, thdd = syms(model, "m", "L", "g", "theta", "theta_ddot")
    assert_same(eom.residuals[0], m * L**2 * thdd + m * g * L * sin(th))


def test_double_pendulum_ex_2_4_with_horizontal_force():
    model = load("double_pendulum")
    eom = derive_equations(model)
    m1, m2, L1, L2, g, F = syms(model, "m1", "m2", "L1", "L2", "g", "F")
    t1, t2, t1d, t2d, t1dd, t2dd = syms(model, "theta1", "theta2", "theta1_dot", "theta2_dot",
                                        "theta1_ddot", "theta2_ddot")
    book1 = ((m1 + m2) * L1**2 * t1dd + m2 * L1 * L2 * (t2dd * cos(t2 - t1) - t2d**2 * sin(t2 - t1))
             + (m1 + m2) * g * L1 * sin(t1) - F * L1 * cos(t1))
    book2 = (m2 * L2**2 * t2dd + m2 * L1 * L2 * (t1dd * cos(t2 - t1) + t1d**2 * sin(t2 - t1))
             + m2 * g * L2 * sin(t2) - F * L2 * cos(t2))
    assert_same(eom.residuals[0], book1)
    assert_same(eom.residuals[1], book2)
    book_mass = sympy.Matrix([[(m1 + m2) * L1**2, m2 * L1 * L2 * cos(t2 - t1)],
                              [m2 * L1 * L2 * cos(t2 - t1), m2 * L2**2]])
    assert sympy.simplify(eom.mass_matrix - book_mass) == sympy.zeros(2, 2)


def test_generalized_forces_form_equals_virtual_work_form():
    raw = yaml_dict("double_pendulum")
    del raw["virtual_work"]
    raw["generalized_forces"] = {"theta1": "F*L1*cos(theta1)", "theta2": "F*L2*cos(theta2)"}
    a = derive_equations(load("double_pendulum"))
    b = derive_equations(lagrangian_from_dict(raw))
    for x, y in zip(a.residuals, b.residuals):
        assert sympy.simplify(x - y) == 0


def test_two_links_with_spring_ex_1_6_energies_from_geometry():
    model = load("two_links_spring")
    m, L, g, k, th, thd, thdd = syms(model, "m", "L", "g", "k", "theta", "theta_dot", "theta_ddot")
    # geometry (see the config): O at origin, link 1 O->A, link 2 A->B, B slides on y = 0
    t = sympy.Symbol("t")
    q = sympy.Function("q")(t)
    G1 = sympy.Matrix([L / 2 * cos(q), -L / 2 * sin(q)])
    G2 = sympy.Matrix([3 * L / 2 * cos(q), -L / 2 * sin(q)])
    B = sympy.Matrix([2 * L * cos(q), 0])
    v1, v2 = G1.diff(t), G2.diff(t)
    omega = q.diff(t)  # both links turn at |theta_dot|
    J = m * L**2 / 12
    T_geom = (m * v1.dot(v1) + J * omega**2 + m * v2.dot(v2) + J * omega**2) / 2
    V_geom = m * g * G1[1] + m * g * G2[1] + k / 2 * (2 * L - B[0]) ** 2
    to_model = {q.diff(t): thd}
    T_geom = T_geom.subs(to_model).subs(q, th)
    V_geom = V_geom.subs(q, th)
    assert sympy.simplify(model.kinetic - T_geom) == 0
    assert sympy.simplify(model.potential - V_geom) == 0
    eom = derive_equations(model)
    book = (2 * m * L**2 * (thdd * (sympy.Rational(1, 3) + sin(th)**2) + thd**2 * sin(th) * cos(th))
            - m * g * L * cos(th) + 4 * k * L**2 * (1 - cos(th)) * sin(th))
    assert_same(eom.residuals[0], book)


def test_two_mass_chain_hamilton_ex_2_7():
    model = load("two_mass_chain_lagrange")
    ham = hamilton_equations(model)
    m1, m2, k1, k2, Q1, Q2 = syms(model, "m1", "m2", "k1", "k2", "Q1", "Q2")
    q1, q2 = model.q
    p1, p2 = ham.p
    assert sympy.simplify(ham.qdot[0] - p1 / m1) == 0
    assert sympy.simplify(ham.qdot[1] - p2 / m2) == 0
    assert sympy.simplify(ham.pdot[0] - (-(k1 + k2) * q1 + k2 * q2 + Q1)) == 0
    assert sympy.simplify(ham.pdot[1] - (k2 * q1 - k2 * q2 + Q2)) == 0
    H_book = p1**2 / (2 * m1) + p2**2 / (2 * m2) + k1 * q1**2 / 2 + k2 * (q2 - q1)**2 / 2
    assert sympy.simplify(ham.hamiltonian - H_book) == 0


def test_hamilton_equals_lagrange_for_the_double_pendulum():
    """q' = dH/dp and p' = -dH/dq + Q reproduce the Lagrange accelerations numerically."""
    model = load("double_pendulum")
    ham = hamilton_equations(model)
    eom = derive_equations(model)
    vals = {model.symbols[k]: v for k, v in model.parameters.items()}
    point = {model.q[0]: 0.7, model.q[1]: -0.4, model.qdot[0]: 0.3, model.qdot[1]: -1.1,
             model.symbols["F"]: 0.5}
    momenta = [mk.subs(vals).subs(point) for mk in ham.momenta]
    at_qp = {**vals, model.q[0]: 0.7, model.q[1]: -0.4, ham.p[0]: momenta[0], ham.p[1]: momenta[1],
             model.symbols["F"]: 0.5}
    qdot = [float(e.subs(at_qp)) for e in ham.qdot]
    assert np.allclose(qdot, [0.3, -1.1], atol=1e-12)
    # p' from Lagrange: d/dt(dL/dq') = sum dp/dq q' + dp/dq' q''
    acc = eom.accelerations([0.7, -0.4], [0.3, -1.1], [0.5])
    accs = dict(zip(model.qddot, acc))
    pdot_lagr = [float(sum(sympy.diff(mk, c) * v for c, v in zip(model.q, model.qdot)).subs(vals).subs(point)
                       + sum(sympy.diff(mk, v) * a for v, a in zip(model.qdot, model.qddot)).subs(vals)
                       .subs(point).subs(accs)) for mk in ham.momenta]
    pdot_ham = [float(e.subs(at_qp)) for e in ham.pdot]
    assert np.allclose(pdot_ham, pdot_lagr, rtol=1e-10, atol=1e-12)


def test_hamilton_rejects_non_quadratic_kinetic_energy():
    model = lagrangian_from_dict({"coordinates": ["x"], "kinetic": "x_dot**4 + x_dot**2", "potential": "x**2"})
    with pytest.raises(ModelError, match="quadratic"):
        hamilton_equations(model)


# ----------------------------------------------------------------------------- numerics
def test_numeric_accelerations_match_symbolic_solution():
    model = load("double_pendulum")
    eom = derive_equations(model)
    q, qd, u = [0.9, -0.3], [0.4, 1.2], [2.0]
    acc = eom.accelerations(q, qd, u)
    point = {**{model.symbols[k]: v for k, v in model.parameters.items()},
             **dict(zip(model.q, q)), **dict(zip(model.qdot, qd)), model.symbols["F"]: 2.0,
             **dict(zip(model.qddot, acc))}
    assert max(abs(float(r.subs(point))) for r in eom.residuals) < 1e-12
    dyn = eom.numeric({"m2": 3.0})
    assert dyn.mass(q)[1, 1] == pytest.approx(3.0)


def test_state_jacobian_matches_finite_differences():
    from structctl_ros.core.nonlinear import finite_difference_jacobian

    dyn = derive_equations(load("double_pendulum")).numeric()
    x = np.array([0.8, -1.9, 1.3, -0.7])
    exact = dyn.state_jacobian(x, [0.3])
    approx = finite_difference_jacobian(dyn, x, [0.3])
    assert np.allclose(exact, approx, rtol=1e-6, atol=1e-7)


# ----------------------------------------------------------------------------- equilibria
def test_pendulum_down_stable_up_unstable():
    eqs = find_equilibria(derive_equations(load("pendulum")))
    assert [round(float(e.q[0]), 12) for e in eqs] == [0.0, round(np.pi, 12)]
    down, up = eqs
    assert down.stability == "stable" and down.stable
    assert np.all(down.stiffness_eigenvalues > 0)            # Hessian of V positive definite
    assert np.allclose(down.eigenvalues.real, 0.0, atol=1e-9)
    assert np.allclose(np.abs(down.eigenvalues.imag), np.sqrt(9.81))
    assert up.stability == "unstable" and not up.stable
    assert np.max(up.eigenvalues.real) == pytest.approx(np.sqrt(9.81))
    with pytest.raises(ModelError, match="indefinite"):
        up.linearization.to_structural_model()


def test_exact_equilibria_of_the_pendulum():
    eqs = find_equilibria(load("pendulum"), exact=True, grid_points=1)
    assert sorted(round(float(e.q[0]), 12) for e in eqs) == [0.0, round(np.pi, 12)]


def test_double_pendulum_equilibria_only_down_down_is_stable():
    eqs = find_equilibria(derive_equations(load("double_pendulum")))
    assert len(eqs) == 4
    stable = [e for e in eqs if e.stable]
    assert len(stable) == 1 and np.allclose(stable[0].q, 0.0)


def test_two_links_equilibrium_balances_gravity_and_spring():
    model = load("two_links_spring")
    eqs = find_equilibria(model, bounds={"theta": (0.0, np.pi / 2)}, grid_points=7)
    stable = [e for e in eqs if e.stable]
    assert stable
    th = float(stable[0].q[0])
    p = model.parameters
    assert -p["m"] * p["g"] * p["L"] * np.cos(th) + 4 * p["k"] * p["L"]**2 * (1 - np.cos(th)) * np.sin(th) \
        == pytest.approx(0.0, abs=1e-9)


def test_linearized_double_pendulum_about_down_position():
    model = load("double_pendulum")
    lin = linearize(derive_equations(model), [0.0, 0.0])
    p = model.parameters
    m1, m2, L1, L2, g = (p[k] for k in ("m1", "m2", "L1", "L2", "g"))
    M = np.array([[(m1 + m2) * L1**2, m2 * L1 * L2], [m2 * L1 * L2, m2 * L2**2]])
    K = np.diag([(m1 + m2) * g * L1, m2 * g * L2])
    assert np.allclose(lin.mass, M, rtol=1e-14) and np.allclose(lin.stiffness, K, rtol=1e-14)
    assert np.allclose(lin.damping, 0.0)
    assert np.allclose(lin.input_matrix[:, 0], [L1, L2])
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(M, K), np.zeros((2, 2))]])
    assert np.allclose(lin.A, A)
    assert np.allclose(lin.B[2:, 0], np.linalg.solve(M, [L1, L2]))
    sm = lin.to_structural_model()
    assert sm.dof_names == ("theta1", "theta2")
    ss = lin.to_state_space()
    assert ss.output_names == ("theta1", "theta2", "tip_x")
    assert np.allclose(ss.C[2], [L1, L2, 0, 0])


def test_linearization_with_rayleigh_dissipation_and_velocity_force():
    model = lagrangian_from_dict({
        "coordinates": ["x"], "parameters": {"m": 2.0, "k": 8.0, "c": 0.5, "d": 0.25},
        "kinetic": "m/2*x_dot**2", "potential": "k/2*x**2",
        "dissipation": "c/2*x_dot**2", "generalized_forces": {"x": "-d*x_dot"}})
    eq = find_equilibria(model)
    assert len(eq) == 1 and eq[0].stability == "asymptotically_stable"
    assert eq[0].linearization.damping[0, 0] == pytest.approx(0.75)


def test_linearize_away_from_equilibrium_raises():
    with pytest.raises(ModelError, match="not an equilibrium"):
        linearize(load("pendulum"), [0.5])


# ----------------------------------------------------------------------------- formatting
def test_format_equations_plain_and_latex():
    eom = derive_equations(load("double_pendulum"))
    text = format_equations(eom)
    assert "theta1_ddot" in text and "F*L1*cos(theta1)" in text
    tex = format_equations(eom, latex=True)
    assert "\\ddot{\\theta}_{1}" in tex and "\\begin{align*}" in tex
    ham = format_equations(hamilton_equations(load("two_mass_chain_lagrange")))
    assert "q1_dot = p_q1/m1" in ham


# ----------------------------------------------------------------------------- bad input
def yaml_dict(name):
    import yaml

    return yaml.safe_load((CONFIG / f"{name}.yaml").read_text())


@pytest.mark.parametrize("key, value, field, fragment", [
    ("kinetic", "1/2*m*L**2*phi_dot**2", "kinetic", "'phi_dot'"),
    ("potential", "m*g*L*(1 - cos(theta)) + theta_dot", "potential", "'theta_dot'"),
    ("kinetic", "__import__('os').system('true')", "kinetic", "'__import__'"),
    ("kinetic", "theta.__class__", "kinetic", "'.'"),
    ("potential", "m*g*L*(1 - cos(theta)", "potential", "valid expression"),
    ("potential", "2**10**10", "potential", "exponent"),
    ("potential", "sin(theta, theta)", "potential", "valid expression"),
    ("potential", "m*1j", "potential", "imaginary"),
])
def test_bad_expressions_name_the_field(key, value, field, fragment):
    raw = yaml_dict("pendulum")
    raw[key] = value
    with pytest.raises(ConfigError) as info:
        lagrangian_from_dict(raw)
    assert info.value.field == field
    assert fragment in str(info.value)


def test_input_not_allowed_in_kinetic_energy():
    raw = yaml_dict("double_pendulum")
    raw["kinetic"] += " + F*theta1_dot"
    with pytest.raises(ConfigError, match="'F' \\(input\\) is not allowed") as info:
        lagrangian_from_dict(raw)
    assert info.value.field == "kinetic"


def test_virtual_work_must_be_linear_in_virtual_displacements():
    raw = yaml_dict("double_pendulum")
    raw["virtual_work"] = "F*delta_theta1**2"
    with pytest.raises(ConfigError, match="linear") as info:
        lagrangian_from_dict(raw)
    assert info.value.field == "virtual_work"


@pytest.mark.parametrize("mutate, field", [
    (lambda r: r.pop("coordinates"), "coordinates"),
    (lambda r: r.__setitem__("coordinates", []), "coordinates"),
    (lambda r: r.__setitem__("generalized_forces", {"theta3": "F"}) or r.pop("virtual_work"),
     "generalized_forces.theta3"),
    (lambda r: r["parameters"].__setitem__("m1", "heavy"), "parameters.m1"),
    (lambda r: r["parameters"].__setitem__("g", True), "parameters.g"),
    (lambda r: r.__setitem__("inputs", ["theta1_dot"]), "inputs"),
    (lambda r: r.__setitem__("angles", ["phi"]), "angles[0]"),
    (lambda r: r.__setitem__("potentail", "0"), "potentail"),
    (lambda r: r.__setitem__("generalized_forces", {"theta1": "F"}), "virtual_work"),
    (lambda r: r.__setitem__("coordinates", ["theta1", "sin"]), "coordinates[1]"),
])
def test_bad_config_names_the_field(mutate, field):
    raw = yaml_dict("double_pendulum")
    mutate(raw)
    with pytest.raises(ConfigError) as info:
        lagrangian_from_dict(raw)
    assert info.value.field == field, str(info.value)


def test_parse_expression_numbers_and_xor():
    x = sympy.Symbol("x", real=True)
    assert parse_expression("x^2/2", "f", {"x": x}) == x**2 / 2
    assert parse_expression(3, "f", {}) == 3


def test_load_lagrangian_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_lagrangian(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("coordinates: [x\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_lagrangian(bad)
