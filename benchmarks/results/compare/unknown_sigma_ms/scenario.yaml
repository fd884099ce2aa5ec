# (c) with the mean-square reward: sigma ~ U[0.2, 1] redrawn each episode and never
# observed.  With the ms reward the best open-loop schedule for the sigma-averaged
# return is exact (moment engine + Gauss-Legendre over sigma): the bar a closed-loop
# policy, which can infer sigma from its measurements, has to clear.
preset: unknown_sigma
name: unknown_sigma_ms
reward: ms
