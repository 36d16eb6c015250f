"""The built-in multirotor kinematic simulator of mavstealth (see ``sim.core.runner``)."""
