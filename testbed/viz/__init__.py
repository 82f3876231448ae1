"""Looking at what the testbed produces: report plots (:mod:`testbed.viz.plots`, matplotlib PNG).

Nothing here drives the simulator; plots read results that the experiments computed.
"""
