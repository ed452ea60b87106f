"""The microgrid in closed loop with a set-point controller: the controllers and their
registry, the EMS loop f -> controller -> f_n -> f (fixed point and loop gain), the 40 s
dynamic cases, the quasi-static month and their metrics (docs/model/closed_loop.md)."""
