"""report/index.html: every leaf by id with its figures and its attempts' images, escaped."""

from station.report_page import render


def _annotated():
    leaf = {"id": 6, "class": "leaf_top",
            "shape": {"length": 0.081, "width": 0.032, "area": 0.0019, "height": 0.12},
            "inspection": {
                "outcome": "short", "reason": "coverage 0.04 < 0.60 <script>",
                "predicted_coverage": 0.09, "achieved_coverage": 0.04, "attempts": [
                    {"attempt": 1, "predicted": 0.09, "achieved": 0.04,
                     "images": {"after": "inspection/6/attempt-1/after-1.png",
                                "before": "inspection/6/attempt-1/before-1.png"},
                     "params": {"theta_rad": 0.83, "primitive": "push",
                                "placement": {"side": "above", "offset_m": 0.015},
                                "manipulation": {"kind": "push", "d_m": 0.0117,
                                                 "phi_rad": 0.1745}}}]}}
    skipped = {"id": 9, "class": "leaf_top", "shape": None,
               "inspection": {"outcome": "skipped", "reason": "no collision-free plan",
                              "predicted_coverage": None, "achieved_coverage": None,
                              "attempts": []}}
    stem = {"id": 1, "class": "main_stem"}
    return {"components": [stem, skipped, leaf]}


def test_the_page_lists_every_annotated_leaf_with_its_images_before_after():
    html = render(_annotated(), {"leaves_found": 2, "coverage_mean": 0.04}, "run-1")
    assert '<a href="#leaf-6">6</a>' in html and '<a href="#leaf-9">9</a>' in html
    assert 'id="leaf-1"' not in html  # stems are not annotated, not listed
    assert html.index('id="leaf-6"') < html.index('id="leaf-9"')  # by id
    before = html.index('src="../inspection/6/attempt-1/before-1.png"')
    after = html.index('src="../inspection/6/attempt-1/after-1.png"')
    assert before < after  # before on the left
    assert "8.1" in html and "19.0" in html  # length in cm, area in cm²
    assert "θ 48°" in html and "d 1.2 cm" in html and "ring above the blade" in html
    assert "no collision-free plan" in html


def test_text_from_files_is_escaped():
    html = render(_annotated(), {}, "<run>")
    assert "<script>" not in html and "&lt;script&gt;" in html
    assert "&lt;run&gt;" in html
