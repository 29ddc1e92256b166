"""The fit's progress bar (`ccjax._fit.progress`): silent unless on a terminal."""

import io

from ccjax._fit.progress import Progress


def test_progress_bar_only_on_terminals():
    quiet = io.StringIO()
    bar = Progress(10, "fit", stream=quiet)
    bar.update(3, loss=0.5)
    bar.close()
    assert quiet.getvalue() == ""
    loud = io.StringIO()
    bar = Progress(10, "fit", stream=loud, force=True)
    bar.update(5, loss=0.25, rms=0.001)
    bar.close()
    text = loud.getvalue()
    assert text.startswith("\r") and "5/10" in text and "loss 0.25" in text and "ETA" in text
    assert text.endswith("\n")
