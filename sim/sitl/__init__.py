"""ArduCopter SITL in the loop: start real autopilot instances on loopback (``harness``) with the
parameters the missions need (``params``)."""
