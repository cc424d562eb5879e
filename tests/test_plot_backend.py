"""Importing the library leaves matplotlib's backend alone, and the figures it writes are not blank."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.slow  # subprocesses, servers or whole studies: not in `pytest -m "not slow"`

SCRIPT = textwrap.dedent("""
    import sys

    import matplotlib
    import numpy as np

    before = (matplotlib.get_backend(), matplotlib.rcParams["backend"])
    import pipeline.analysis.report
    import pipeline.cli.main
    import pipeline.scoring.plots
    from pipeline.scoring.evaluate import ManoeuvreScore

    assert (matplotlib.get_backend(), matplotlib.rcParams["backend"]) == before, ("import", before,
                                                                                 matplotlib.get_backend())
    f = np.linspace(50.0, 100.0, 200)
    locked = 1.0 + np.sin(f / 7.0) ** 2
    score = ManoeuvreScore("run-up", aear=1.5, band_hz=(50.0, 100.0), effective_bands_hz=[(60.0, 80.0)],
                           frequency_hz=f, locked=locked, active=0.8 * locked)
    path = pipeline.scoring.plots.plot_scores([[("run-up", score)]], sys.argv[1], "amplitude (rad/s²)")
    assert (matplotlib.get_backend(), matplotlib.rcParams["backend"]) == before, ("plot", before,
                                                                               matplotlib.get_backend())
    assert "matplotlib.pyplot" not in sys.modules
    print(before[0])
""")


@pytest.mark.parametrize("backend", ["svg", "pdf"])
def test_importing_and_plotting_keep_the_backend(tmp_path, backend):
    import matplotlib.image as mpimg
    import numpy as np

    png = tmp_path / "scores.png"
    env = {**os.environ, "MPLBACKEND": backend}
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(png)], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().lower() == backend
    pixels = mpimg.imread(png)[..., :3]
    assert float(np.var(pixels)) > 0
