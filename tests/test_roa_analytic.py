"""Estimators against regions known exactly."""

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from casroa.certificates.converged_set import prove_converged_set
from casroa.control import NoInput, close_loop, find_equilibrium
from casroa.roa import (
    GridSettings,
    RaySettings,
    SamplingSettings,
    Slice2D,
    convex_hull,
    estimate_grid,
    estimate_rays,
    estimate_sampling,
    polygon_area,
)
from casroa.simulate import CasadiBatchSimulator, Outcome, SimulationSettings
from casroa.systems import cubic_strip, van_der_pol_reversed


def make_sim(system, horizon, jobs=2):
    cl = close_loop(system, NoInput())
    eq = find_equilibrium(cl, np.zeros(2))
    sim = CasadiBatchSimulator(cl, prove_converged_set(cl, eq), SimulationSettings(dt=0.01, horizon=horizon), jobs=jobs)
    return sim, Slice2D.through(system.state_names, system.state_names, eq.x_star)


def strip_disk_area(R):
    """Area of {|x| < 1} inside the disk of radius R."""
    return 2 * (np.sqrt(R**2 - 1) + R**2 * np.arcsin(1 / R))


@pytest.fixture(scope="module")
def strip_sim():
    return make_sim(cubic_strip(), horizon=30.0)


def test_rays_find_the_strip(strip_sim):
    sim, sl = strip_sim
    R = 3.0
    res = estimate_rays(sim, sl, RaySettings(n_rays=128, tolerance=1e-3, max_radius=R, n_scan=8))
    phi = res.angles
    exact_r = np.minimum(1 / np.maximum(np.abs(np.cos(phi)), 1e-300), R)
    hit_max = 1 / np.maximum(np.abs(np.cos(phi)), 1e-300) > R
    assert np.array_equal(res.reached_max, hit_max)
    assert np.all(np.abs(res.radius[~hit_max] - exact_r[~hit_max]) <= 1e-3)
    # Each ray's bracket holds the exact crossing, so the inner and outer polygons hold the exact one.
    assert np.all(res.radius_lo[~hit_max] <= exact_r[~hit_max]) and np.all(exact_r[~hit_max] <= res.radius_hi[~hit_max])
    assert res.summary()["fraction_reached_max_radius"] == pytest.approx(hit_max.mean())
    # The ray polygon is inscribed; with 128 rays its area is within 1 % of the exact area.
    assert res.area == pytest.approx(strip_disk_area(R), rel=1e-2)
    assert res.multiple_crossings.sum() == 0 and res.verify_changed == 0
    assert res.verify_spacing == pytest.approx(R / (8 * 8))


def test_grid_bounds_contain_the_strip(strip_sim):
    sim, sl = strip_sim
    R = 3.0
    res = estimate_grid(sim, sl, GridSettings(half_width=R, initial_cells=8, max_depth=4, clip_radius=R))
    exact = strip_disk_area(R)
    assert res.area_lower <= exact <= res.area_upper
    assert res.area == pytest.approx(exact, rel=0.02)
    # Refinement follows the boundary: far fewer corners than a uniform grid of the finest cells.
    assert res.points.shape[0] < 0.3 * (8 * 2**4 + 1) ** 2


class RadialOutcomes:
    """A stand-in simulator whose outcome depends on the slice radius alone: converged iff ``ok(r)``."""

    nx = 2

    def __init__(self, ok):
        self.ok = ok

    def run(self, X0, progress=None):
        from casroa.simulate import BatchResult

        X0 = np.asarray(X0)
        conv = self.ok(np.linalg.norm(X0, axis=1), X0)
        return BatchResult(outcome=np.where(conv, Outcome.CONVERGED, Outcome.DIVERGED).astype(np.int8),
                           final=X0, steps=np.zeros(len(X0), int))


def test_rays_flag_a_region_that_is_not_star_shaped():
    # Converged iff |a| < 1 or 2 < |a| < 3: rays along +-a leave at 1 and come back at 2 (seen by the scan).
    sim = RadialOutcomes(lambda r, X: (np.abs(X[:, 0]) < 1) | ((np.abs(X[:, 0]) > 2) & (np.abs(X[:, 0]) < 3)))
    sl = Slice2D.through(("a", "b"), ("a", "b"), [0.0, 0.0])
    res = estimate_rays(sim, sl, RaySettings(n_rays=8, tolerance=1e-2, max_radius=4.0, n_scan=16))
    # Rays along +-a cross out at 1 and back in at 2: flagged; rays along +-b never leave.
    assert res.multiple_crossings[[0, 4]].all()
    assert res.reached_max[[2, 6]].all()
    assert res.radius[0] == pytest.approx(1.0, abs=1e-2)


def test_two_crossings_inside_one_scan_gap_are_found_and_the_first_is_kept():
    """Converged iff r < 1.2 or 1.4 < r < 1.8: the scan (spacing 1) sees converged points at 1 and
    none beyond 2, so bisection alone brackets the *outer* crossing, 1.8 (area 10.2 instead of 4.5)."""
    sim = RadialOutcomes(lambda r, X: (r < 1.2) | ((r > 1.4) & (r < 1.8)))
    sl = Slice2D.through(("a", "b"), ("a", "b"), [0.0, 0.0])
    res = estimate_rays(sim, sl, RaySettings(n_rays=32, tolerance=1e-3, max_radius=4.0, n_scan=4))
    assert res.verify_spacing == pytest.approx(0.125)
    assert np.all(res.radius_lo <= 1.2) and np.all(res.radius_hi >= 1.2) and np.all(res.radius_hi < 1.2 + 2e-3)
    assert res.multiple_crossings.all() and res.verify_changed == 32
    assert res.area_lower <= np.pi * 1.2 ** 2 <= res.area_upper * 1.01  # inscribed 32-gon of the disc
    assert res.summary()["rays_with_multiple_crossings"] == 32
    # Checked more coarsely than the gap, the gap is not seen: the spacing is what the result promises.
    coarse = estimate_rays(sim, sl, RaySettings(n_rays=32, tolerance=1e-3, max_radius=4.0, n_scan=4,
                                                verify_spacing=1.0))
    assert coarse.radius == pytest.approx(np.full(32, 1.8), abs=1e-3) and coarse.verify_spacing == 1.0


def two_attractors():
    """``a' = -a (a - 1)(a - 2)``, ``b' = -b``: stable equilibria at a = 0 and a = 2, a saddle at
    a = 1; the origin's basin is exactly ``a < 1``, the other ``a > 1``."""
    from casroa.systems import ControlSystem

    x = ca.SX.sym("x", 2)
    return ControlSystem(name="two_attractors", state_names=("a", "b"), input_names=(), x=x, u=ca.SX(0, 1),
                         rhs=ca.vertcat(-x[0] * (x[0] - 1) * (x[0] - 2), -x[1]))


def test_the_other_attractors_basin_is_outside():
    sim, sl = make_sim(two_attractors(), horizon=40.0)
    # The proven converged set stays inside the origin's basin (a < 1).
    t = sim.stopping
    assert np.sqrt(t.level / t.V.P[0, 0]) < 1
    R = 3.0
    # Area of the disc of radius R where a < 1.
    exact = np.pi * R ** 2 - (R ** 2 * np.arccos(1 / R) - np.sqrt(R ** 2 - 1))
    grid = estimate_grid(sim, sl, GridSettings(half_width=R, initial_cells=8, max_depth=4, clip_radius=R))
    assert grid.area_lower <= exact <= grid.area_upper
    rays = estimate_rays(sim, sl, RaySettings(n_rays=128, tolerance=1e-3, max_radius=R, n_scan=8))
    assert rays.area_lower <= exact * 1.001 and exact <= rays.area_upper * 1.001
    assert rays.area == pytest.approx(exact, rel=1e-2)
    # The other attractor and its surroundings: never converged (to x* = 0).
    res = sim.run([[2.0, 0.0], [1.5, 1.0], [2.5, -1.0]])
    assert not np.any(res.outcome == Outcome.CONVERGED)


def van_der_pol_cycle_area(mu=1.0):
    """Independent reference: integrate the forward Van der Pol onto its limit cycle."""
    f = lambda t, z: [z[1], -z[0] + mu * (1 - z[0] ** 2) * z[1]]
    sol = solve_ivp(f, [0, 80], [2.0, 0.0], rtol=1e-12, atol=1e-12, dense_output=True)
    t = np.linspace(50, 80, 300001)
    z = sol.sol(t)
    up = np.flatnonzero((z[1][:-1] < 0) & (z[1][1:] >= 0))
    tt = np.linspace(t[up[0]], t[up[1]], 100001)
    return polygon_area(sol.sol(tt).T)


def test_rays_give_the_van_der_pol_cycle_area():
    sim, sl = make_sim(van_der_pol_reversed(mu=1.0), horizon=200.0)
    res = estimate_rays(sim, sl, RaySettings(n_rays=256, tolerance=1e-3, max_radius=4.0, n_scan=16))
    ref = van_der_pol_cycle_area()
    assert ref == pytest.approx(13.72, abs=0.01)
    assert res.area == pytest.approx(ref, rel=5e-3)
    assert res.reached_max.sum() == 0 and res.counts["undecided"] == 0


def test_sampling_is_seeded_and_its_hull_is_of_converged_points(strip_sim):
    sim, sl = strip_sim
    s = SamplingSettings(box=((-2, 2), (-2, 2)), n_initial=60, n_boundary=30, seeds=(7, 8))
    a, b = estimate_sampling(sim, sl, s), estimate_sampling(sim, sl, s)
    assert np.array_equal(a.areas, b.areas) and np.array_equal(a.points, b.points)
    c = estimate_sampling(sim, sl, SamplingSettings(box=((-2, 2), (-2, 2)), n_initial=60, n_boundary=30, seeds=(9,)))
    assert c.areas[0] != a.areas[0]
    for d in a.draws:
        assert d.points.shape == (90, 2)
        conv = d.points[d.outcomes == Outcome.CONVERGED]
        assert np.all(np.abs(conv[:, 0]) < 1)
        assert d.area == pytest.approx(convex_hull(conv)[1])
        assert d.area < 2 * 4  # inside the strip within the box
    assert a.area == pytest.approx(a.areas.mean())


def test_polygon_and_hull_areas():
    sq = np.array([[0, 0], [2, 0], [2, 1], [0, 1]], float)
    assert polygon_area(sq) == pytest.approx(2.0)
    pts = np.vstack([sq, [[1, 0.5]]])
    verts, area = convex_hull(pts)
    assert area == pytest.approx(2.0) and len(verts) == 4
    assert convex_hull(np.array([[0, 0], [1, 1], [2, 2]]))[1] == 0.0


def test_an_estimate_cut_short_by_its_horizon_says_so():
    """Undecided points count as not converged: with a horizon far below the loop's time constant
    half the points are undecided, and the summary must say so rather than pass the area off as the ROA."""
    from test_interval import pendulum

    from casroa.engines import make_simulator
    from casroa.report.warnings import WarningKind, consistency_warnings

    cl, lqr = pendulum(3.0)
    eq = find_equilibrium(cl, [0, 0])
    target = prove_converged_set(cl, eq, P=lqr.S)
    sl = Slice2D.through(("theta", "omega"), cl.state_names, eq.x_star)
    sim = make_simulator(cl, target, SimulationSettings(horizon=0.3))
    short = estimate_sampling(sim, sl, SamplingSettings(box=((-2, 2), (-2, 2)), n_initial=40, n_boundary=10,
                                                        seeds=(1,))).summary()
    (warning,) = consistency_warnings({"sampling": short})
    assert warning.kind is WarningKind.MANY_UNDECIDED
    assert warning.text.startswith(f"sampling: {short['counts']['undecided']} of ") and "longer simulation.horizon" in warning.text
    # Below the threshold, no warning; rays (and grid) crowd their points at the boundary, where
    # undecided points are the rule, and are not judged by their fraction.
    counts = {**short["counts"], "undecided": 0}
    assert consistency_warnings({"sampling": {**short, "counts": counts}}) == []
    rays = estimate_rays(sim, sl, RaySettings(n_rays=16, tolerance=1e-2, max_radius=10.0, n_scan=8)).summary()
    assert rays["counts"]["undecided"] > 0.3 * sum(rays["counts"].values()) and consistency_warnings({"rays": rays}) == []


def test_a_roa_that_is_not_star_shaped_is_reported():
    """The pendulum under LQR with |u| <= 3 (tests/test_interval.py): its slice ROA is not star-shaped
    from x*, so rays (first crossing) and grid (everything) disagree beyond their bounds, and the
    report says so."""
    from test_interval import pendulum

    from casroa.certificates.converged_set import describe_converged_set
    from casroa.engines import make_simulator
    from casroa.report import markdown_table
    from casroa.report.warnings import WarningKind, consistency_warnings

    cl, lqr = pendulum(3.0)
    eq = find_equilibrium(cl, [0, 0])
    sim = make_simulator(cl, prove_converged_set(cl, eq, P=lqr.S), SimulationSettings(horizon=30.0))
    sl = Slice2D.through(("theta", "omega"), cl.state_names, eq.x_star)
    rays = estimate_rays(sim, sl, RaySettings(n_rays=64, tolerance=1e-2, max_radius=10.0, n_scan=16))
    grid = estimate_grid(sim, sl, GridSettings(half_width=10.0, initial_cells=16, max_depth=4, clip_radius=10.0))
    assert rays.multiple_crossings.sum() > 32 and rays.area_upper < grid.area_lower
    (warning,) = consistency_warnings({"rays": rays.summary(), "grid": grid.summary()})
    assert warning.kind is WarningKind.RAYS_AND_GRID_DISAGREE and "not star-shaped" in warning.text
    # Rays and grid that agree give no warning.
    assert consistency_warnings({"rays": rays.summary(), "grid": {**grid.summary(), "area_lower": 9.0}}) == []
    summary = {"problem": {"name": "p", "description": ""}, "status": "complete", "warnings": [warning.text],
               "equilibrium": {"state_names": ["theta", "omega"], "offset": [0.0, 0.0]},
               "settings": {"plant": "pendulum", "slice": {"states": ["theta", "omega"]},
                            "simulation": {"dt": 0.01, "horizon": 30.0, "method": "rk4"},
                            "converged_set": describe_converged_set(sim.stopping)},
               "estimates": {"rays": rays.summary(), "grid": grid.summary()}}
    table = markdown_table(summary)
    assert "**Warning**: rays [" in table and "level proven by interval" in table


def test_figure_trajectories_are_simulated_outside_the_plots(strip_sim):
    import casroa.plots.roa as plots
    from casroa.roa import RaySettings
    from casroa.roa.figure_trajectories import figure_trajectories
    from casroa.simulate import SimulationSettings

    assert not any(name.startswith("simulate") for name in vars(plots))  # plotting only draws
    sim, sl = strip_sim
    res = estimate_rays(sim, sl, RaySettings(n_rays=16, tolerance=1e-2, max_radius=2.0, n_scan=4))

    class Variant:  # what a figure needs of a problem's variant
        slice = sl
        closed_loop = close_loop(cubic_strip(), NoInput())
        converged_set = sim.stopping

    shown = figure_trajectories(Variant, [res], SimulationSettings(dt=0.01, horizon=30.0), 4)
    assert 1 <= len(shown) <= 4
    for t in shown:
        assert t.arrows_at.shape == t.velocity.shape == (12, 2)
        end = np.array([t.xy[-1][0], t.xy[-1][1]])
        assert sim.stopping.contains(end[None, :])[0]  # each ends where it entered the converged set
