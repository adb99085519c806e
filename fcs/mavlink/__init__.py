"""The FCS's MAVLink adapter: the links, their dispatch and loops, the telemetry, the commander and the parameter
service; apart from the control code, which never needs a MAVLink type.

Nothing is imported here: :mod:`fcs.mavlink.heartbeat` and :mod:`fcs.mavlink.addresses` are imported before the
heavy modules at start-up (:mod:`fcs.__main__`).
"""
