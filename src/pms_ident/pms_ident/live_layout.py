"""The Foxglove layout of the lab, ``config/pms_lab.json``, built with ``foxglove.layouts``.

Velocity and its setpoint, the applied voltage (axis fixed at the DAC's +-2.5 V) with the
command, the position and its setpoint, the velocity controller's state, the diagnostics and
a Parameters panel. The same topics are in the lab's MCAP bags, so the layout shows a bag as
it shows the live rig. Topics are those of a rig in the root namespace.

Run ``python -m pms_ident.live_layout PATH`` to write it (the test checks that the shipped
file is what this module builds).
"""

from __future__ import annotations

import sys

import foxglove.layouts as fl

from pms_controllers.controller_node import STATE_FIELDS

__all__ = ['DAC_LIMIT', 'lab_layout', 'main']

#: The DAC's range [V] (SPEC section 1).
DAC_LIMIT = 2.5


def _state(controller: str, field: str) -> str:
    return f'/{controller}/state.data[{STATE_FIELDS.index(field)}]'


def _plot(title: str, series: list[tuple[str, str]], **config) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=path, label=label, timestamp_method='receiveTime')
               for path, label in series], show_legend=True, **config))


def lab_layout() -> fl.Layout:
    """Return the lab's live-view layout.

    Returns
    -------
    foxglove.layouts.Layout
        Plots on the left (velocity, voltage, position), state, diagnostics and parameters
        on the right.
    """
    plots = fl.SplitContainer(direction='column', items=[
        fl.SplitItem(content=_plot('velocity [rad/s]', [
            ('/joint_states.velocity[0]', 'velocity'),
            (_state('velocity_controller', 'setpoint'), 'setpoint')])),
        fl.SplitItem(content=_plot('voltage [V]', [
            ('/joint_states.effort[0]', 'applied'), ('/voltage_command.data', 'command')],
            min_y_value=-DAC_LIMIT, max_y_value=DAC_LIMIT)),
        fl.SplitItem(content=_plot('position [rad]', [
            ('/joint_states.position[0]', 'position'),
            (_state('position_controller', 'setpoint'), 'setpoint')])),
    ])
    side = fl.SplitContainer(direction='column', items=[
        fl.SplitItem(content=fl.RawMessagesPanel(
            title='velocity controller state (' + ', '.join(STATE_FIELDS) + ')',
            config=fl.RawMessagesConfig(topic_path='/velocity_controller/state'))),
        fl.SplitItem(content=fl.DiagnosticsSummaryPanel(
            config=fl.DiagnosticsSummaryConfig(topic_to_render='/diagnostics'))),
        fl.SplitItem(content=fl.ParametersPanel(title='parameters (driver, controllers)')),
    ])
    return fl.Layout(content=fl.SplitContainer(direction='row', items=[
        fl.SplitItem(proportion=2, content=plots), fl.SplitItem(proportion=1, content=side)]))


def main(argv: list[str] | None = None) -> int:
    """Write the layout to the path given (stdout without one)."""
    argv = sys.argv[1:] if argv is None else argv
    text = lab_layout().to_json() + '\n'
    if argv:
        with open(argv[0], 'w') as file:
            file.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
