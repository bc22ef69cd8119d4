"""Sources and sinks of records: MCAP files (``mcap_io``), ROS bags (``ros``), HIRO trial folders
(``hiro``), any recording on disk (``sources``), zenoh sessions and publishers (``zenoh_io``), and the
commands built on them (``commands``: import, replay, record, recover, router).

Modules are imported by name; importing this package loads none of them (nor zenoh or mcap).
"""
