"""The bottom layer: vehicle and firmware parameters, units, the state layout, the
rigid-body dynamics, the firmware's attitude stack and the batched simulator.

Nothing here imports from any other agiletrack subpackage."""
