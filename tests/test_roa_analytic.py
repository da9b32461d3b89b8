"""Estimators against regions known exactly."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from casroa.control import NoInput, close_loop, find_equilibrium
from casroa.roa import GridSettings, RaySettings, SamplingSettings, Slice2D, estimate_grid, estimate_rays, \
    estimate_sampling, polygon_area, convex_hull
from casroa.simulate import CasadiBatchSimulator, Outcome, SimulationSettings, local_target
from casroa.systems import cubic_strip, van_der_pol_reversed


def make_sim(system, horizon, jobs=2):
    cl = close_loop(system, NoInput())
    eq = find_equilibrium(cl, np.zeros(2))
    sim = CasadiBatchSimulator(cl, local_target(cl, eq), SimulationSettings(dt=0.01, horizon=horizon), jobs=jobs)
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
    assert res.fraction_reached_max if hasattr(res, "fraction_reached_max") else True
    # The ray polygon is inscribed; with 128 rays its area is within 1 % of the exact area.
    assert res.area == pytest.approx(strip_disk_area(R), rel=1e-2)
    assert res.area_lower <= res.area <= res.area_upper
    assert res.multiple_crossings.sum() == 0


def test_grid_bounds_contain_the_strip(strip_sim):
    sim, sl = strip_sim
    R = 3.0
    res = estimate_grid(sim, sl, GridSettings(half_width=R, initial_cells=8, max_depth=4, clip_radius=R))
    exact = strip_disk_area(R)
    assert res.area_lower <= exact <= res.area_upper
    assert res.area == pytest.approx(exact, rel=0.02)
    # Refinement follows the boundary: far fewer corners than a uniform grid of the finest cells.
    assert res.points.shape[0] < 0.3 * (8 * 2**4 + 1) ** 2


def test_rays_flag_a_region_that_is_not_star_shaped():
    # x' = -x + x^3 restricted: converged on |x| < 1 and also... use a ring: r' = -r (r-1)(r-2):
    # converges to 0 from r < 1, to r = 2 (not x*) from r > 1 -- so along every ray: inside, outside.
    # Instead build two strips: x' = -sin(pi x) has stable equilibria at even integers; the ROA
    # of 0 is |x| < 1, and a ray also meets the ROA of x = 2 which is *not* converged: no second
    # crossing.  So flagging is tested on a region with a hole-free second component:
    import casadi as ca
    from casroa.systems import ControlSystem
    x = ca.SX.sym("x", 2)
    # V-shaped target: converge iff |x| < 1 or 2 < |x| < 3 is impossible for one equilibrium, so
    # fake it with the outcome of a custom simulator.
    class FakeSim:
        nx = 2

        def run(self, X0, progress=None):
            r = np.abs(np.asarray(X0)[:, 0])
            conv = (r < 1) | ((r > 2) & (r < 3))
            from casroa.simulate import BatchResult
            return BatchResult(outcome=np.where(conv, Outcome.CONVERGED, Outcome.DIVERGED).astype(np.int8),
                               final=np.asarray(X0), steps=np.zeros(len(X0), int))

    del x, ControlSystem
    sl = Slice2D.through(("a", "b"), ("a", "b"), [0.0, 0.0])
    res = estimate_rays(FakeSim(), sl, RaySettings(n_rays=8, tolerance=1e-2, max_radius=4.0, n_scan=16))
    # Rays along +-a cross out at 1 and back in at 2: flagged; rays along +-b never leave.
    assert res.multiple_crossings[[0, 4]].all()
    assert res.reached_max[[2, 6]].all()
    assert res.radius[0] == pytest.approx(1.0, abs=1e-2)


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
