import pytest

from tests.conftest import gen, make_policy, reach_reward
from vls.evaluation.plots import plot_trace
from vls.steering import preset, steer


def test_plot_trace_writes_a_png(tmp_path):
    res = steer(make_policy("ddpm"), None, reach_reward(), preset("vls", particles=4), gen(0))
    path = plot_trace(res, tmp_path / "sub" / "trace.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res.trace.clear()
    with pytest.raises(ValueError, match="no trace"):
        plot_trace(res, tmp_path / "empty.png")
