"""monitor/: runtime monitoring under faults, sweeps over scenarios, their reports.

- `config`: settings (shape and sweepable parts), scenarios, repair schedules,
  stop reasons;
- `catalogue`: the paper's fault cases, `action:top<k>`, fault-name resolution;
- `store`: a monitoring run directory (rows, per-scenario files, checkpoint);
- `loop`: the monitoring loop (check, repair, batched episodes, counts) for many
  scenarios in one compiled program;
- `report`: the paper's figures per scenario and the summary table.
"""

from mjx_standup.monitor.catalogue import CATALOGUE, PAPER_FAULTS, resolve
from mjx_standup.monitor.config import (
    Mode,
    MonitorConfig,
    MonitorError,
    Scenario,
    Schedule,
    Stop,
    parse_schedule,
    scenarios,
)
from mjx_standup.monitor.loop import monitor
from mjx_standup.monitor.store import COLUMNS, Row

__all__ = [
    "CATALOGUE",
    "COLUMNS",
    "PAPER_FAULTS",
    "Mode",
    "MonitorConfig",
    "MonitorError",
    "Row",
    "Scenario",
    "Schedule",
    "Stop",
    "monitor",
    "parse_schedule",
    "resolve",
    "scenarios",
]
