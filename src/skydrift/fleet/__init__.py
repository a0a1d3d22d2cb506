"""Fleet mode: MAVLink ingest, sharded scoring workers and durable warnings on NATS JetStream.

An optional extra (``pip install 'skydrift[fleet]'``: nats-py, msgpack); ``skydrift monitor``
stays the one-machine default.  See docs/scaling.md for the design and its measured cost.
"""
