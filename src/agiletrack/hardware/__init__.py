"""Hardware: the wire protocol shared by the virtual Crazyflie and the flight code,
the software-in-the-loop server (``sitl``), pose sources, the cflib link and the
flight loop (``fly``).

Sits above :mod:`agiletrack.experiments`; nothing below imports it."""
