"""Short ACM files for the e2e tests and the tools: a hover at 1000 m with the events a run needs, and ACM 1's
climb and pitch-up compressed (a short run where the allocator saturates: the thrusts hit their limits and the
tilts their rate limits). One definition for all of them."""

from __future__ import annotations

from pathlib import Path

PAPER = Path(__file__).resolve().parents[1] / "configs" / "vehicles" / "paper.toml"


def hover_acm(name: str, *, duration_s: float, events: str = "", vehicle: Path = PAPER) -> str:
    """The ACM file text: ``vehicle`` hovering at 1000 m for ``duration_s``, then ``events`` (``[[event]]``
    tables, as TOML text)."""
    return f"""
[acm]
name = "{name}"
vehicle_file = "{vehicle}"
duration_s = {duration_s}
[initial]
h_m = 1000.0
""" + events


def short_acm1(name: str, *, duration_s: float, start_s: float, final: str = "") -> str:
    """The ACM file text: hover at 1000 m, then from ``start_s`` climb to 1050 m at 4 m/s and pitch to 5 deg at
    0.01 rad/s; ``final`` is an optional ``[final]`` table's body."""
    text = hover_acm(name, duration_s=duration_s, events=f"""[[event]]
t_s = {start_s}
kind = "position"
h_m = 1050.0
h_rate_m_per_s = 4.0
[[event]]
t_s = {start_s}
kind = "pitch"
theta_deg = 5.0
rate_rad_per_s = 0.01
""")
    return text + (f"[final]\n{final}" if final else "")
