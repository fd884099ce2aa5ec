import time, numpy as np
from consensus_env.scenario.spec import get_scenario
from agents.certificate_open import open_certificate
for name in ['leader_ring10','link_failure_ring10','delay_ring10']:
    t=time.time(); sc=get_scenario(name)
    c=open_certificate(sc)
    print(name, 'time', round(time.time()-t,2), 'rate', c.rate, 'factor', c.factor, 'centre', c.centre[:3], 'interval', c.interval, c.interval_in_range(), 'betas', c.betas[:3])
