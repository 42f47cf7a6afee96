"""ROS-free identification of the PMS velocity model G(s) = k / (tau s + 1) (handout Q5–Q9).

Inputs are numpy arrays of one synchronous recording: ``t`` [s], ``u`` [V] (the voltage held
over the interval that ended at each sample, u[k] on (t[k-1], t[k]]) and ``y`` [rad/s],
plus optionally the experiment's segment marks (:mod:`pms_ident.segment_marks`).

- :mod:`.segmentation`: check a recording, find its segments from marks or from u alone;
- :mod:`.step`: step method (log-slope, as the handout, and nonlinear least squares);
- :mod:`.frequency`: sine fits, Bode points and a first-order fit to them;
- :mod:`.output_error`: the whole-record fit of k, tau and the dead time (any excitation);
- :mod:`.validation`: exact simulation on a measured input and the NRMSE fit;
- :mod:`.figures`: PNG figures (imported on its own, so matplotlib loads only when used).

Step, frequency and output-error results build a :class:`pms_sim.first_order.FirstOrderModel` with
``.model()``.

Typical use (``t, u, y`` from a bag, ``marks`` from ``experiment/segments`` if recorded)::

    segments = segments_from_marks(decode_mark(text) for text in marks)   # or None
    steps = identify_steps(t=t, u=u, y=y, segments=segments)
    model = steps.model(experiment='run 3')           # a FirstOrderModel, save_model() it
    validate_model(model=model, t=t2, u=u2, y=y2).fit_percent
"""

from pms_ident.identification.errors import IdentificationError
from pms_ident.identification.frequency import (
    TAU_DEFINITION_FREQUENCY, FrequencyPoint, FrequencyResult, SineFit, fit_sine,
    identify_frequency)
from pms_ident.identification.output_error import (
    TAU_DEFINITION_OUTPUT_ERROR, OutputErrorFit, fit_output_error)
from pms_ident.identification.segmentation import (
    check_recording, detect_segments, find_segments, segment_span)
from pms_ident.identification.step import (
    TAU_DEFINITION_STEP, TAU_DEFINITION_STEP_NONLINEAR, StepEstimate, StepIdentification,
    StepNonlinearFit, StepResult, identify_step, identify_steps)
from pms_ident.identification.validation import (
    ValidationResult, first_order_scan, nrmse_fit, simulate_first_order, validate_model)

__all__ = [
    'IdentificationError',
    'check_recording', 'segment_span', 'find_segments', 'detect_segments',
    'TAU_DEFINITION_STEP', 'TAU_DEFINITION_STEP_NONLINEAR', 'StepNonlinearFit', 'StepResult',
    'StepEstimate', 'StepIdentification', 'identify_step', 'identify_steps',
    'TAU_DEFINITION_FREQUENCY', 'SineFit', 'FrequencyPoint', 'FrequencyResult', 'fit_sine',
    'identify_frequency',
    'TAU_DEFINITION_OUTPUT_ERROR', 'OutputErrorFit', 'fit_output_error',
    'ValidationResult', 'first_order_scan', 'simulate_first_order', 'nrmse_fit',
    'validate_model',
]
