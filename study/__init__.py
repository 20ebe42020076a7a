"""The studies: cross-period, cross-city and sim-to-real tables from resumable cells.

Last stage of ``sumo_scenarios -> gen -> model -> study``. Within it, by job: the catalogue
(:mod:`study.catalogue`), the data (:mod:`study.data`), the cells (:mod:`study.cells`), the runner
(:mod:`study.runner`) and the tables (:mod:`study.tables`), imported in that order.
"""

from gen.startup import quiet_start

quiet_start()  # a Ctrl-C during the command's imports is one line, not a traceback
