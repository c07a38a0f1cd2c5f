"""Position, reference and velocity (world NED) with the estimator's health beside them."""

from __future__ import annotations

from rich.text import Text

from groundstation.tui.widgets.base import DIM, WARN, FrameWidget

NIS_HIGH = 100.0  # 6 measured dimensions: this large, the poses disagree with the model ([safety] max_nis)


class StatePanel(FrameWidget):
    DEFAULT_CSS = """
    StatePanel { height: 4; padding: 0 1; }
    """

    def draw(self) -> Text:
        f = self.frame
        t = Text(no_wrap=True, overflow="crop")
        t.append("NED " + " ".join(f"{c:>7}" for c in "xyz") + "     ", style=DIM)
        t.append("│ estimator ", style=DIM)
        healthy = f.estimator_healthy
        t.append("ok" if healthy else "UNHEALTHY", style="bold #3fbf5f" if healthy else f"bold {WARN}")
        t.append(f"  NIS {f.nis:5.2f}", style="" if f.nis < NIS_HIGH else WARN)
        rows = (("pos", f.position, "m"), ("ref", f.reference, "m"), ("vel", f.velocity, "m/s"))
        for name, v, unit in rows:
            t.append(f"\n{name:<4}", style="bold")
            t.append(" ".join(f"{x:+7.3f}" for x in v) + f" {unit:<3} ")
            t.append("│ ", style=DIM)
            if name == "pos":
                t.append("σf̂ " + " ".join(f"{x:.3f}" for x in f.f_sigma) + " N")
            elif name == "ref":
                t.append(f"hover {f.hover_thrust:.3f}  thrust {f.thrust:.3f}")
            elif f.hand is not None:
                active = any(f.hand)
                t.append("hand ", style=DIM)
                t.append(" ".join(f"{x:+.1f}" for x in f.hand) + " N", style="bold #ff9d2e" if active else DIM)
            else:
                t.append(f"|v| {sum(x * x for x in f.velocity) ** 0.5:.2f} m/s", style=DIM)
        return t
