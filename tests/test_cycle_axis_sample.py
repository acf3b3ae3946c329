"""A cycle's axis sample is built without validation (``cycle._axis_sample``): it must hold
exactly what validating the same values gives, field for field and type for type."""

from __future__ import annotations

from gateway.control.cycle import _axis_sample
from gateway.control.supervisor import Supervisor
from gateway.control.telemetry import AxisSample
from gateway.plc.signal_names import TROLLEY
from tests.image_support import inputs, sensors
from tests.test_cycle_schedule import PROFILE


def check(sample: AxisSample) -> None:
    validated = AxisSample.model_validate(dict(sample))
    assert validated == sample
    for name in AxisSample.model_fields:
        assert type(getattr(sample, name)) is type(getattr(validated, name)), name


def test_an_axis_sample_holds_what_validation_would_give() -> None:
    supervisor = Supervisor(PROFILE)
    image = inputs(drive_ready=True, estop_ok=True, remote_enable=True, trolley_speed_mps=0.25)
    seen = sensors(theta1_rad=0.01, theta2_rad=-0.02)
    for t in (0.0, 0.02, 0.04):
        outputs = supervisor.step(t, image)
        status = supervisor.status.axes[TROLLEY]
        check(_axis_sample(outputs.axes[TROLLEY], image.axes[TROLLEY], seen.axes[TROLLEY], status))
        check(_axis_sample(outputs.axes[TROLLEY], None, None, status))
