"""The real data: NGSIM's file format, its readers onto the canonical trajectory table, the writer
of a table as an NGSIM file, the car-following pairs, smoothing, and the one NGSIM run
(``gen-ngsim``) that the studies call too."""
