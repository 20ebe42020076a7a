"""The studies: cross-period, cross-city and sim-to-real tables from resumable cells.

Last stage of ``sumo_scenarios -> gen -> model -> study``.
"""

from gen.startup import quiet_start

quiet_start()  # a Ctrl-C during the command's imports is one line, not a traceback
