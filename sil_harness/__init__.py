"""Software-in-the-loop harness: the only package that composes abs_hil and rig_sim.

It runs the controller against the rig physics in one process, without a bus, to
reproduce the paper's simulation (§3.1). The HIL path never uses it.
"""
