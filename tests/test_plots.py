"""`pagstream evaluate --plots DIR`: real PNGs of the expected sizes, not blank."""

import numpy as np
from PIL import Image


def colours(path) -> int:
    q = (np.asarray(Image.open(path).convert("RGB")) // 16).reshape(-1, 3).astype(np.int32)
    return len(np.unique(q[:, 0] * 256 + q[:, 1] * 16 + q[:, 2]))  # one int per colour: a 1-D unique


def test_plots_are_written_and_drawn(evaluation, bundled):
    out = evaluation[1]  # evaluate recordings/ --model --online --protocol paper ... --plots DIR
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == [
        "accuracy-vs-k-behavior.png",
        "accuracy-vs-k-outcome.png",
        "codemap.png",
        "confusion-behavior.png",
        "confusion-kind.png",
        "confusion-outcome.png",
    ]
    w, h = Image.open(out / "codemap.png").size
    assert w == 1200 and h == int(100 * max(3.0, 0.22 * len(bundled) + 1.2))
    assert colours(out / "codemap.png") > 15, "the codemap shows many symbol colours"
    assert Image.open(out / "accuracy-vs-k-outcome.png").size == (1200, 360)
    for n in names:
        assert colours(out / n) > 5, n
