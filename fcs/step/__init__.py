"""The stages of the control step (:class:`fcs.control_step.ControlStep` runs them in order, one module each).

- :mod:`.state_source`: the state flown on, the plant's truth or the EKF's estimate;
- :mod:`.guards`: refusals of a state, holds of the last command, the disarmed step and the forced-disarm ramp;
- :mod:`.guidance`: timed setpoints and requests, the outer loops and the NDI law (the controller);
- :mod:`.allocation`: the allocator with effectiveness scaling and probing, its rebuilds and locks, its flags;
- :mod:`.detection`: actuator failure detection around :mod:`fcs.detection`, its locks to the allocation;
- :mod:`.output`: the step's answer and its record;
- :mod:`.context`: what every stage shares (limits, settings in force, faults, armed state, last command).

Nothing is imported here.
"""
