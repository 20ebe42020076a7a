"""The studies: cross-period, cross-city and sim-to-real tables from resumable cells.

Last stage of ``sumo_scenarios -> gen -> model -> study``.
"""
