"""The progress bar: one line per update interval in a log, final count and rate."""

import io

from mixline.progress import Progress


def test_log_lines_show_count_and_rate():
    log = io.StringIO()
    with Progress(4, "synth", unit="images", done=1, stream=log, every_s=0.0) as bar:
        for _ in range(3):
            bar.update()
    lines = log.getvalue().splitlines()
    assert lines[0].startswith("synth [") and "1/4 images" in lines[0]
    assert "4/4 images" in lines[-1] and "images/s" in lines[-1]
    assert len(lines) == 4  # start, three updates; closing repeats nothing


def test_a_finished_job_prints_one_line():
    log = io.StringIO()
    Progress(5, "synth", done=5, stream=log).close()
    assert len(log.getvalue().splitlines()) == 1
