"""monitor/: runtime monitoring under faults, sweeps over scenarios, their reports.

- `catalogue`: the paper's fault cases, `action:top<k>`, fault-name resolution;
- `loop`: the monitoring loop (check, repair, batched episodes, counts) for many
  scenarios in one compiled program, with resumable run directories;
- `report`: the paper's figures per scenario and the summary table.
"""

from mjx_standup.monitor.catalogue import CATALOGUE, PAPER_FAULTS, resolve
from mjx_standup.monitor.loop import (
    COLUMNS,
    MonitorConfig,
    MonitorError,
    Scenario,
    monitor,
    parse_schedule,
)

__all__ = [
    "CATALOGUE",
    "COLUMNS",
    "PAPER_FAULTS",
    "MonitorConfig",
    "MonitorError",
    "Scenario",
    "monitor",
    "parse_schedule",
    "resolve",
]
