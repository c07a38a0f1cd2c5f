"""`groundstation reproduce fig4`: the paper's interaction experiment, flown through the real stack
(the simulated vehicle in its own process, MAVLink 2 and mocap over UDP), drawn like Fig. 4."""

from __future__ import annotations

import sys
from pathlib import Path

from groundstation import demo, plots, report
from groundstation.config import Config


async def fig4(cfg: Config, out_png: str | Path) -> int:
    out_png = Path(out_png)
    result = await demo.run(cfg, demo.DemoOptions(scenario="fig4"))
    plots.figure(result.out_dir / "flight.csv", out_png, result.out_dir / "truth.csv", cfg.switching.threshold_n,
                 title="Fig. 4 reproduced on the simulated vehicle (grey: interaction mode)")
    table = out_png.with_suffix(".md")
    table.write_text(f"# {out_png.name}: the fig4 scenario\n\n" + report.table(result.report)
                     + f"\nFlight log: `{result.out_dir / 'flight.csv'}`\n")
    print(f"figure: {out_png}\ntable: {table}", file=sys.stderr)
    return result.code
