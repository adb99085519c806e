"""Control laws: NDI inner loop, outer position/attitude loops, pilot-command shaping."""
