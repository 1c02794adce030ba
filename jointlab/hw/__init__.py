"""Running controllers on a robot: drivers, the 1 kHz loop, safety, logs, fault injection.

driver (Driver interface, InProcessDriver), protocol (the UDP joint protocol), server (the
joint server behind ``jointlab serve-sim``), udp (UdpDriver), safety (SafetyMonitor), loop
(the deadline-scheduled loop; its MCAP logs are written by ``jointlab.log.mcap``), faults
(fault injection), runner (``jointlab run NAME --robot URL``). See docs/hardware.md.
"""
