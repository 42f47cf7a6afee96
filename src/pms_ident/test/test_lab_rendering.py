"""The lab's figures drawn in worker processes, and the page that embeds them once written.

pms_ident.lab.rendering and pms_ident.lab.html_page.
"""

import os
import signal

import numpy as np
import pytest

from pms_ident.lab.handout_page import _plot_open_loop
from pms_ident.lab.html_page import HtmlPage
from pms_ident.lab.rendering import InlineRenderer, Renderer

CURVE = {'t': np.linspace(0.0, 2.0, 201), 'y': 1.0 - np.exp(-np.linspace(0.0, 2.0, 201) / 0.1)}
OPTIONS = {'ylabel': 'speed [rad/s]', 'title': 'step', 'zoom': 0.1}


def assert_stopped(renderer):
    """Every worker has exited and been reaped."""
    for pid in renderer.pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_the_page_embeds_a_figure_drawn_after_it_was_placed(tmp_path):
    page = HtmlPage(title='t', directory=tmp_path)
    page.section('Q10', 'x')
    path = tmp_path / 'figures' / 'q10.png'
    page.figure(path, 'Q10: a step')
    page.figure(tmp_path / 'never.png', 'never drawn')
    InlineRenderer().draw(_plot_open_loop, CURVE, path, **OPTIONS)  # after figure()
    html = page.write().read_text()
    assert html.count('src="data:image/png;base64,') == 1
    assert 'figure missing: never.png' in html


@pytest.mark.system
def test_workers_draw_the_same_file_as_the_lab_process(tmp_path):
    InlineRenderer().draw(_plot_open_loop, CURVE, tmp_path / 'inline.png', **OPTIONS)
    renderer = Renderer()
    try:
        renderer.draw(_plot_open_loop, CURVE, tmp_path / 'worker.png', **OPTIONS)
        renderer.wait()
    finally:
        renderer.close()
    assert (tmp_path / 'worker.png').read_bytes() == (tmp_path / 'inline.png').read_bytes()
    assert_stopped(renderer)


@pytest.mark.system
def test_a_figure_that_fails_in_a_worker_fails_the_wait(tmp_path):
    renderer = Renderer()
    try:
        renderer.draw(_plot_open_loop, {'t': CURVE['t'], 'y': CURVE['y'][:10]},
                      tmp_path / 'bad.png', **OPTIONS)
        with pytest.raises(ValueError, match='same first dimension'):
            renderer.wait()
    finally:
        renderer.close()
    assert_stopped(renderer)


@pytest.mark.system
def test_closing_with_figures_queued_stops_the_workers_at_once(tmp_path):
    renderer = Renderer()
    for number in range(20):
        renderer.draw(_plot_open_loop, CURVE, tmp_path / f'{number}.png', **OPTIONS)
    renderer.close()  # as on Ctrl-C or an error: the queue is dropped
    assert_stopped(renderer)
    assert len(list(tmp_path.glob('*.png'))) < 20


@pytest.mark.system
def test_a_worker_that_died_fails_the_wait_instead_of_hanging(tmp_path):
    renderer = Renderer(workers=1)
    try:
        os.kill(renderer.pids[0], signal.SIGKILL)
        renderer.draw(_plot_open_loop, CURVE, tmp_path / 'lost.png', **OPTIONS)
        with pytest.raises(RuntimeError, match='ended before it drew _plot_open_loop'):
            renderer.wait()
    finally:
        renderer.close()
    assert_stopped(renderer)
