"""The importer over the whole HIRO data set, when it sits beside the repo (../shared/data/hiro)."""

import pytest

from pagstream.cli import main
from pagstream.recorders.mcap_io import read_metadata
from pagstream.recorders.sources import read_run

from .conftest import ROOT

HIRO = ROOT.parent / "shared" / "data" / "hiro"


@pytest.mark.skipif(not HIRO.is_dir(), reason=f"{HIRO} not present (the data set is not part of the repo)")
def test_import_all_176_trials_and_report_counts(tmp_path, capsys):
    assert main(["import", "hiro", str(HIRO), "-o", str(tmp_path), "-q"]) == 0
    out = capsys.readouterr().out
    assert "imported 176 trials (real_failure 6, real_success 35, sim_failure 135)" in out
    assert "0 errors" in out
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) == 176
    kind_of = {f: dict(read_metadata(f))["pag.run"]["kind"] for f in files if f.name.startswith("XX")}
    wanted = {"none", "+r", "-r", "+x", "-y"}
    assert wanted <= set(kind_of.values())
    for k in wanted:  # as a reader of the file sees it (read_run on all 135 would cost ~4 s)
        f = next(f for f, v in kind_of.items() if v == k)
        assert read_run(f).kind == k, f
