"""Physical constants that several layers share (robots, control, tasks, analysis).

Each is defined once here; the modules that use them import them (``vicesbook.tasks`` re-reads
nothing from elsewhere).
"""

# N: the robot's payload, above which contact forces are penalised (paper, section V) and at
# which the sim-to-real proxy's safety stop fires (the real Panda's, section V-C)
PAYLOAD = 40.0

# m: a contact torque tau counts as the force tau / 0.05 m: the force at the tool centre point
# (5-6 cm from the flange on both tools) that loads the flange with the same moment
CONTACT_TORQUE_LEVER = 0.05
