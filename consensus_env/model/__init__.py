"""The model of the paper: the network (graph, Laplacian, channels), the noise intensities
and the gains (the one gain parser).  Imports nothing above ``consensus_env.constants``."""
