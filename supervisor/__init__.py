"""The three supervisor boards (servo communication, force acquisition, kinematics).

Not built yet: it comes with the supervisor issue; each board will be a thin
read -> update -> write loop over kinematics/ and protocol/.
"""
