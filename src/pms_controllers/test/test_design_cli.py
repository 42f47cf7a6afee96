"""Tests of ``ros2 run pms_controllers design`` (design_cli.main)."""

import contextlib
import io

import pytest
import yaml

from pms_controllers.design_output import PARAMETER_NAMES
from pms_controllers.design_cli import main
from pms_sim.first_order import FirstOrderModel, save_model


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    """Run the CLI once on the ideal model; return (exit code, output directory, stdout)."""
    directory = tmp_path_factory.mktemp('design')
    model = save_model(FirstOrderModel(k=168.29, tau=0.01017), directory / 'model.yaml')
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(['--model', str(model), '--output', str(directory / 'out')])
    return code, directory / 'out', stdout.getvalue()


def test_cli_succeeds_and_prints_the_table(run):
    code, _, stdout = run
    assert code == 0
    assert stdout.splitlines()[0].startswith('loop / case')
    assert 'position P (10 % OS)' in stdout


@pytest.mark.parametrize('node', ['velocity_controller', 'position_controller'])
def test_cli_writes_parameter_files_with_floats(run, node):
    _, directory, _ = run
    text = (directory / f'{node}.yaml').read_text()
    values = yaml.safe_load(text)['/**']['ros__parameters']
    assert tuple(values) == PARAMETER_NAMES
    for name, value in values.items():
        assert type(value) is (str if name == 'antiwindup_strategy' else float), name
    assert values['u_clamp_min'] == -2.5 and values['u_clamp_max'] == 2.5


def test_cli_position_gain(run):
    _, directory, _ = run
    data = yaml.safe_load((directory / 'design.yaml').read_text())
    assert data['position_p']['p'] == pytest.approx(0.418, rel=0.01)
    assert 'position P + tachometer' in (directory / 'step_metrics.txt').read_text()


@pytest.mark.parametrize('content', [
    None, 'model: [unclosed', 'just text', 'model: {k: 168.29}', 'model: {k: -1.0, tau: 0.01}',
    'model: {k: 168.29, tau: -0.01}',
], ids=['missing', 'not-yaml', 'no-mapping', 'no-tau', 'negative-k', 'negative-tau'])
def test_cli_bad_model_is_one_line_exit_1(tmp_path, capsys, content):
    path = tmp_path / 'model.yaml'
    if content is not None:
        path.write_text(content)
    assert main(['--model', str(path), '--output', str(tmp_path / 'out')]) == 1
    captured = capsys.readouterr()
    assert captured.out == ''
    assert len(captured.err.splitlines()) == 1
    assert captured.err.startswith('design: error:')
    assert 'Traceback' not in captured.err


def test_cli_unwritable_output_is_one_line_exit_1(tmp_path, capsys):
    model = save_model(FirstOrderModel(k=168.29, tau=0.01017), tmp_path / 'model.yaml')
    blocker = tmp_path / 'file'
    blocker.write_text('')
    assert main(['--model', str(model), '--output', str(blocker / 'out')]) == 1
    assert len(capsys.readouterr().err.splitlines()) == 1
