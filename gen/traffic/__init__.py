"""Traffic analysis over any canonical trajectory table, simulated or real: the macroscopic fields
(speed, flow, density), spacing and headways, stop-and-go waves, and the behaviour figures (how
hard the traffic is to predict)."""
