"""The field-conditions study (issue 26 item 4): the robust NMPC on the Python closed loop
(:func:`controller.nmpc.simulate_closed_loop`) with the conditions an exoskeleton on a person
meets: hops that vary from hop to hop and a lagging, rate-limited actuator (the plant's own,
:mod:`.cases`), noisy measurements as a hook (:mod:`.loop`), a body weight the controller is
not told; cases drawn from two disjoint seed sets, TUNE (looked at while changing the
controller) and REPORT (held out) (:mod:`.cases`); per case the unassisted peak, the robust
NMPC's worst peak after hop 1 against the threshold, the harm and the impulse per hop
(:mod:`.report`).
``python -m cosim field [--quick] [--seeds tune|report] [--out DIR]`` (:mod:`.command`).
"""
