"""roa.png shows every certificate where it can be seen: one too small for the slice's panel is
drawn on a panel below at its own scale, one smaller still in an inset there; no legend or title
covers a panel."""

from pathlib import Path

import numpy as np
import pytest

from casroa.certificates.certificate import Certificate, CertificateStatus, QuadraticV
from casroa.problems import build_problem, load_problem
from casroa.run import estimate

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def vdp():
    problem = build_problem(load_problem(ROOT / "problems" / "van_der_pol_reversed.toml"))
    rays = estimate(problem, "rays")
    return problem, list(rays)


def _cert(name, x_star, level):
    return Certificate(name=name, V=QuadraticV(centre=np.asarray(x_star, float), P=np.eye(2)), level=level,
                       status=CertificateStatus.PROVEN, state_names=("x1", "x2"))


def _figure(monkeypatch, variant, results, tmp_path):
    import casroa.plots.roa as roa

    kept = []
    monkeypatch.setattr(roa, "_save", lambda fig, path: kept.append(fig) or path)
    roa.plot_roa(variant, results, tmp_path / "roa.png", title_prefix="test")
    return kept[0]


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def test_visible_certificates_stay_on_the_slice_and_small_ones_go_below(vdp, monkeypatch, tmp_path):
    problem, rays = vdp
    v = problem.main
    x = v.equilibrium.x_star
    visible = _figure(monkeypatch, v, rays + [_cert("interval", x, 1.0)], tmp_path)
    assert len(visible.axes) == 1  # the converged set and V <= 1 can be seen on the slice itself
    small = _figure(monkeypatch, v, rays + [_cert("interval", x, 1.0), _cert("robust", x, 1e-4),
                                            _cert("sos", x, 1e-10)], tmp_path)
    main, zoom = small.axes[:2]
    labels = main.get_legend_handles_labels()[1]
    assert any(lab.startswith("robust SOS certificate: drawn below") for lab in labels)
    assert any(lab.startswith("interval certificate: V <= 1") for lab in labels)
    assert "robust" in zoom.get_title() and len(zoom.child_axes) == 1  # the SOS set, 1e3 times smaller: inset
    assert "SOS" in zoom.child_axes[0].get_title()
    small.canvas.draw()
    r = small.canvas.get_renderer()
    legend = small.legends[0].get_window_extent(r)
    for ax in (main, zoom):
        assert not _overlap(legend, ax.get_tightbbox(r))
    # The inset's title stays clear of the panel's (an inset in an upper corner once touched it).
    assert not _overlap(zoom.child_axes[0].title.get_window_extent(r), zoom.title.get_window_extent(r))


def test_validated_cells_too_small_for_the_slice_are_drawn_below(vdp, monkeypatch, tmp_path):
    import dataclasses

    problem, rays = vdp
    # Four cells of 0.02 beside x*, proven at once (they start in the converged set): a few
    # thousandths of the slice's span.
    settings = dict(problem.spec.estimator_settings)
    settings["validated"] = dataclasses.replace(settings["validated"], half_width=0.02, initial_cells=2, max_depth=0)
    small = dataclasses.replace(problem, spec=dataclasses.replace(problem.spec, estimator_settings=settings))
    cells = estimate(small, "validated")
    assert cells[0].summary()["n_certified"] == 4
    fig = _figure(monkeypatch, problem.main, rays + cells, tmp_path)
    main, zoom = fig.axes[:2]
    assert "validated cells" in zoom.get_title()
    # The zoom is at the cells' scale: its view is within a few times their 0.04 extent.
    assert np.ptp(zoom.get_xlim()) < 0.2
    # On the slice's panel the cells' union is outlined above the points that would hide it.
    from matplotlib.contour import ContourSet

    outline = [c for c in main.collections if isinstance(c, ContourSet)]
    assert len(outline) == 1 and outline[0].get_zorder() > 3
    corners = np.vstack([p.vertices for p in outline[0].get_paths()])
    x = problem.main.equilibrium.x_star
    assert np.allclose(corners.min(axis=0), x - 0.02) and np.allclose(corners.max(axis=0), x + 0.02)
