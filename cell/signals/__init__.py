"""Signal processing of the cell's measurements: numpy only, no devices, no clock.

:mod:`.grip_force` turns the two load-cell traces of a pull test into the paper's grip force; the
real HX711 driver and the simulated fixture both hand their traces to it.
"""
