"""`dvrk-sf oracle --task psm-gauze-retrieve --record PAGE` shows the grasp and the lift, read back from the
three.js scene in headless Chromium under WebDriver: the page is loaded with a probe script that seeks the recorded
animation and reports the world positions of the gauze and of the jaw's wrist-yaw frame."""

from __future__ import annotations

import json

import numpy as np
import pytest

from diagrams import cli
from dvrk_drake.kinematics import PSM_JAW_TIP_OFFSET
from tests.chromium import headless_chromium, require_chromium, wait_for

SAMPLES = 30
# Appended to the recorded page: once Meshcat has loaded the animation, seek it to SAMPLES + 1 evenly
# spaced times and write the positions (in the Drake world, the /drake node's frame) into a <pre>.
PROBE = """
<script>
(function probe() {
  const animator = viewer.animator;
  if (!animator.actions || animator.actions.length === 0) { setTimeout(probe, 50); return; }
  const drake = viewer.scene_tree.find(["drake"]).object;
  const where = (path) => {
    drake.updateMatrixWorld(true);
    const object = viewer.scene_tree.find(path).object;
    const m = object.matrixWorld.clone().premultiply(drake.matrixWorld.clone().invert()).elements;
    return [m[12], m[13], m[14]];
  };
  animator.pause();
  const samples = [];
  for (let k = 0; k <= SAMPLES; k++) {
    const t = animator.duration * k / SAMPLES;
    animator.seek(t);
    samples.push({t: t, gauze: where(["drake", "visualizer", "target"]),
                  wrist: where(["drake", "visualizer", "psm", "psm_wrist_yaw_link"])});
  }
  const out = document.createElement("pre");
  out.id = "probe";
  out.textContent = JSON.stringify({duration: animator.duration, samples: samples});
  document.body.appendChild(out);
})();
</script>
""".replace("SAMPLES", str(SAMPLES))


@pytest.mark.browser
def test_the_recorded_gauze_retrieve_page_shows_the_gauze_rising_with_the_jaw(tmp_path, capsys):
    page = tmp_path / "psm-gauze-retrieve.html"
    assert cli.main(["oracle", "--task", "psm-gauze-retrieve", "--episodes", "1", "--record", str(page)]) == 0
    assert "success rate 1.000" in capsys.readouterr().out
    require_chromium()
    probed = tmp_path / "probed.html"
    text = page.read_text()
    assert text.count("</body>") == 1
    probed.write_text(text.replace("</body>", PROBE + "</body>"))
    with headless_chromium(tmp_path / "profile") as browser:
        browser.get(probed.as_uri())
        read_probe = 'const p = document.getElementById("probe"); return p ? p.textContent : null;'
        found = wait_for(
            lambda: browser.execute_script(read_probe),
            90.0,
            "the probe did not run: Meshcat never loaded the animation",
        )
    probe = json.loads(found)
    assert probe["duration"] > 1.0
    gauze = np.array([s["gauze"] for s in probe["samples"]])
    wrist = np.array([s["wrist"] for s in probe["samples"]])
    # Start: the gauze lies on the pad, the jaw well above it.
    assert wrist[0, 2] - gauze[0, 2] > 0.03
    lifted = gauze[:, 2] > gauze[0, 2] + 1e-3
    assert lifted[-1] and not lifted[0]
    first = int(np.argmax(lifted))
    # Before the grasp the gauze stays where it lay while the jaw comes down onto it.
    np.testing.assert_allclose(gauze[:first], np.repeat(gauze[:1], first, axis=0), atol=1e-9)
    assert wrist[first - 1, 2] < wrist[0, 2] - 0.03
    # Grasped: from then on it keeps one offset to the jaw, within the jaw's length of the wrist-yaw axis,
    # and rises with it.
    offsets = gauze[first:] - wrist[first:]
    np.testing.assert_allclose(offsets, np.repeat(offsets[:1], len(offsets), axis=0), atol=1e-6)
    assert np.linalg.norm(offsets[0]) < PSM_JAW_TIP_OFFSET + 0.003
    assert gauze[-1, 2] - gauze[0, 2] > 0.025 and wrist[-1, 2] - wrist[first - 1, 2] > 0.025
