"""notebooks/identify.ipynb runs top to bottom in quick mode (tests/test_notebooks.py's checks: its
plots drawn, its files written in a scratch folder, nothing written into notebooks/)."""
import pytest

pytest.importorskip("nbclient")

from test_notebooks import NB_DIR, run_quick  # noqa: E402


@pytest.mark.slow  # about 75 s under the suite's load; its parts are tested on their own (tests/test_notebooks.py)
def test_identify_notebook_runs_in_quick_mode(tmp_path):
    run_quick(NB_DIR / "identify.ipynb", tmp_path)
