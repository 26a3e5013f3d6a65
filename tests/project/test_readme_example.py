"""The README's "Composing a diagram by hand" block runs as written and does what it says."""

import pathlib
import re

import numpy as np

README = pathlib.Path(__file__).resolve().parents[2] / "README.md"


def _example_block() -> str:
    text = README.read_text()
    section = text[text.index("## Composing a diagram by hand") :]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_composition_example_descends_the_tip_through_ik_and_safety_filter():
    code = _example_block()
    assert len([line for line in code.splitlines() if line.strip()]) < 20
    namespace = {}
    exec(compile(code, str(README), "exec"), namespace)
    simulator, station, control = namespace["simulator"], namespace["station"], namespace["control"]
    context = simulator.get_context()
    tip = station.X_W_psm_jaw_tip(station.GetMyContextFromRoot(context)).translation()
    # 2 s at 0.1 s per tick, 2 mm down per tick, from the home pose (jaw tip 0.1237 m below the RCM).
    X_W_rcm = station.X_W_psm_rcm
    home_tip_z = X_W_rcm.translation()[2] - 0.1237
    assert abs(tip[2] - (home_tip_z - 0.040)) < 0.004
    np.testing.assert_allclose(tip[:2], X_W_rcm.translation()[:2], atol=1e-4)
    counts = control.safety.intervention_counts(control.safety.GetMyContextFromRoot(context))
    assert sum(counts.values()) == 0, counts
