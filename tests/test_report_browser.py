"""report.html in a real browser: offline, equations as MathML, every figure drawn.

Headless Chromium (Debian's ``chromium``; skipped without it, except under ``CI=true``) opens a copy
of the report with a probe script appended that writes what the browser rendered into the
DOM before ``--dump-dom``: the ``<math>`` elements and their laid-out size, each image's
``naturalWidth``, the resources the page fetched and the page's width at a 1200 px window.
Chromium runs with a proxy pointing nowhere (``--proxy-server=127.0.0.1:9``), so anything
fetched from the network would fail to load.
"""

from __future__ import annotations

import json
import re
import subprocess

import numpy as np
import pytest
import swarmshape.symbolic as S
from conftest import require_program
from designs import gains
from matplotlib.figure import Figure
from swarmshape.verify.report import log_plot, summary

from swarmshape import sim, verify

#: Appended before </body>: the rendered facts, as JSON in <pre id="probe">, once the page has loaded.
PROBE = """<script>
window.addEventListener('load', () => {
  const maths = [...document.getElementsByTagName('math')];
  const imgs = [...document.images];
  const probe = {
    math: maths.length,
    math_drawn: maths.filter(m => m.getBoundingClientRect().width > 0 && m.getBoundingClientRect().height > 0).length,
    math_ns: maths.filter(m => m.namespaceURI === 'http://www.w3.org/1998/Math/MathML').length,
    images: imgs.length,
    images_data: imgs.filter(i => i.src.startsWith('data:image/png;base64,')).length,
    images_loaded: imgs.filter(i => i.complete && i.naturalWidth > 0 && i.naturalHeight > 0).length,
    fetched: performance.getEntriesByType('resource').map(e => e.name).filter(n => !n.startsWith('data:')),
    page_width: document.documentElement.scrollWidth,
    window_width: document.documentElement.clientWidth,
    table_right: document.querySelector('table').getBoundingClientRect().right,
    text: document.body.innerText,
  };
  const pre = document.createElement('pre');
  pre.id = 'probe';
  pre.textContent = JSON.stringify(probe);
  document.body.appendChild(pre);
});
</script>"""

#: A detail with a 400-character token that cannot break at a space: the table must still wrap it.
LONG = "robots " + "[" + ",".join(str(k) for k in range(1, 110)) + "]" + " and more text that wraps normally" * 5


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """A verification report of a short run (6 robots, 0.3 s) on the circle: a trajectory, a histogram, equations."""
    count = 6
    setup = sim.Setup(
        name="browser", controller=S.derive(S.circle(1.5)), gains=gains(), count=count, estimate=(0.5, 0.0),
        initial="inside", initial_velocity="zero", seed=0, alpha=np.full(count, 70.0), settings=sim.Settings(duration=0.3),
    )  # fmt: skip
    ctx = verify.Context.from_setup(setup, states=10, robots=6)
    checks = verify.run_checks(ctx, only=["model_structure", "capacity", "vdot_identity", "force_cancellation"])
    checks.append(verify.Check("long_detail", "warning", 1.0, 0.5, LONG))
    out = tmp_path_factory.mktemp("report")
    verify.write_report(ctx, checks, out)
    return out / "report.html"


def _chromium(page, *extra: str) -> subprocess.CompletedProcess:
    exe = require_program("chromium", package="chromium")
    args = [
        exe, "--headless", "--no-sandbox", "--disable-gpu", "--proxy-server=127.0.0.1:9", "--window-size=1200,900",
        f"--user-data-dir={page.parent / 'chromium-profile'}", "--virtual-time-budget=10000", *extra,
    ]  # fmt: skip
    return subprocess.run([*args, page.as_uri()], capture_output=True, text=True, timeout=120, check=True)


def test_the_report_names_no_network_resource(report):
    page = report.read_text()
    # Every src and href is a data: URI (the figures); no script, no stylesheet link, no CDN.
    targets = re.findall(r"""\b(?:src|href)\s*=\s*["']?([^"' >]+)""", page, flags=re.I)
    assert targets and all(t.startswith("data:image/png;base64,") for t in targets), targets
    assert "<script" not in page.lower() and "<link" not in page.lower() and "mathjax" not in page.lower()
    assert not re.search(r"""(?:src|href|url)\s*[=(]\s*["']?(?:https?:)?//""", page, flags=re.I)


def test_chromium_offline_renders_every_equation_as_math_and_loads_every_figure(report):
    probe_page = report.with_name("probe.html")
    probe_page.write_text(report.read_text().replace("</body>", PROBE + "</body>"))
    dom = _chromium(probe_page, "--dump-dom").stdout
    found = re.search(r'<pre id="probe">(.*?)</pre>', dom, flags=re.S)
    assert found, dom[-2000:]
    probe = json.loads(found.group(1).replace("&amp;", "&").replace("&lt;", "<").replace("&gt;", ">").replace("&quot;", '"'))
    # The circle's derived terms: f_1, P_G, Δξ, its derivative, Δ, its derivative, ẋ_r, ẍ_r, s, Y, u,
    # θ̂̇, V_i, V̇_i, g_ij, Δρ_ij, its derivative, Q_ij (symbolic.display.display_terms): 18 equations.
    assert probe["math"] == probe["math_ns"] == probe["math_drawn"] == 18, probe
    # The trajectory panels, the final configuration, the V̇ residual histogram: 3 figures, all decoded.
    assert probe["images"] == probe["images_data"] == probe["images_loaded"] == 3, probe
    assert probe["fetched"] == [], probe["fetched"]
    # Shown as mathematics, not as LaTeX source (the source is only the MathML annotation, not displayed).
    assert "\\frac" not in probe["text"] and "\\left" not in probe["text"] and "$$" not in probe["text"]
    # At 1200 px the page does not scroll sideways: the table, its long detail included, wraps.
    assert probe["page_width"] <= probe["window_width"] <= 1200, probe
    assert probe["table_right"] <= probe["window_width"], probe
    assert "Summary." in probe["text"] and "long_detail" in probe["text"]


def test_chromium_draws_the_report_with_no_network(report, tmp_path):
    shot = tmp_path / "report.png"
    _chromium(report, f"--screenshot={shot}")
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("L"))
    assert img.shape == (900, 1200)
    assert np.mean(img < 128) > 0.005  # text is drawn: some dark pixels on the white page


def test_exact_zeros_on_a_log_panel_are_stated_not_drawn_at_1e_300():
    t = np.arange(5.0)
    fig = Figure()
    ax = fig.subplots()
    # Two of five samples exactly 0: drawn as ticks along the bottom and counted in words.
    assert log_plot(ax, t, np.array([0.0, 1e-17, 0.0, 3e-16, 2e-17]), "‖Σ Δρ_i‖") == 2
    drawn = np.concatenate([ln.get_ydata() for ln in ax.get_lines() if ln.get_transform() is not ax.get_xaxis_transform()])
    assert np.nanmin(drawn) == 1e-17 and ax.get_yscale() == "log"
    assert any("= 0 exactly at 2 of 5 samples" in txt.get_text() for txt in ax.texts)
    # All exactly 0: a linear axis with the line on 0, and the words.
    ax = Figure().subplots()
    assert log_plot(ax, t, np.zeros(5), "‖Σ Δρ_i‖") == 5
    assert ax.get_yscale() == "linear" and list(ax.get_lines()[0].get_ydata()) == [0.0] * 5
    assert any("= 0 exactly at every sample" in txt.get_text() for txt in ax.texts)
    # Positive within a decade (V from 96 to 79): linear, plain numbers; over more, log.
    ax = Figure().subplots()
    assert log_plot(ax, t, np.array([96.0, 85, 80, 79.5, 79]), "V (23)") == 0
    assert ax.get_yscale() == "linear"
    ax = Figure().subplots()
    log_plot(ax, t, np.array([960.0, 85, 80, 79.5, 79]), "V (23)")
    assert ax.get_yscale() == "log"


def test_the_summary_says_what_holds_what_fails_and_why():
    checks = [
        verify.Check("regressor_identity", "passed", 0.0, 1e-9, "symbolically zero; more"),
        verify.Check("model_structure", "failed", 1.0, 0.0, "fails: M symmetric; M symmetric: FAILED, M − Mᵀ = ..."),
        verify.Check("capacity", "warning", 1.1, 0.9, "tight: 100 robots at distance >= 0.3 m; area 7.07"),
        verify.Check("moving_region_identity", "not applicable", None, None, "the region neither rotates nor scales"),
    ]
    text = summary(checks)
    assert text.startswith("1 of 4 checks hold: regressor_identity.")
    assert "Fails (a premise of the stability argument is shown not to hold): model_structure (fails: M symmetric)." in text
    assert "Holds with a caveat: capacity (tight: 100 robots at distance >= 0.3 m)." in text
    assert "Not applicable to this design or run: moving_region_identity." in text
    assert summary(checks[:1]).endswith("No premise of the paper's argument is shown to fail.")


def test_the_summary_quotes_what_decided_the_verdict_with_its_brackets_whole():
    # vdot_nonpositive_trajectory's summary quotes what decided it, not "largest relative
    # increase of V 0.00e+00", the part that held, and vdot_identity's is not cut inside a
    # parenthesis at its "; " ("200 random states of 20 robots (t random").
    checks = [
        verify.Check(
            "vdot_nonpositive_trajectory", "failed", 0.81, 1e-3,
            "1501 samples over 3 s (status ok): largest relative increase of V 0.00e+00 (tolerance 1e-6); from t_s ...",
            reason="V(t) − V(t_s) and ∫ V̇ (29) dt differ by 8.13e-01 of the change (tolerance 0.001)",
        ),
        verify.Check("vdot_identity", "failed", 1e-5, 1e-9, "200 random states (t random; robots in and out): largest residual 1e-05; more"),
        verify.Check("capacity", "warning", 1.0, 0.9, "robots at [" + ", ".join(["0.12345"] * 40) + "]; more"),
    ]  # fmt: skip
    text = summary(checks)
    assert "vdot_nonpositive_trajectory (V(t) − V(t_s) and ∫ V̇ (29) dt differ by 8.13e-01" in text
    assert "vdot_identity (200 random states (t random; robots in and out): largest residual 1e-05)" in text
    # cut to 159 characters + "…" inside the list: "robots at [" is 11, each "0.12345, " 9, so
    # 16 items and "0.12" (11 + 144 + 4 = 159); then the bracket the cut left open
    assert "capacity (robots at [" + "0.12345, " * 16 + "0.12…])." in text
    assert text.count("(") == text.count(")") and text.count("[") == text.count("]")
