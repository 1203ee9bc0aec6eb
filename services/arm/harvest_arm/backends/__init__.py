"""Robot backends behind :class:`~harvest_arm.backends.base.ArmBackend`: ``sim`` (Zenoh, the harvest_sim
service), ``inprocess`` (a harvest_sim scene stepped in this process: tests, benchmarks), ``franka``
(pylibfranka, optional extra, imported only when chosen)."""
