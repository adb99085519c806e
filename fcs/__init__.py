"""Flight-control process: NDI control laws, control allocation, the 100 Hz loop and its MAVLink links."""
