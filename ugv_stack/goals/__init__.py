"""Goals from the ground station: validation, signing, the durable on-robot queue.

``schema`` parses goal JSON / GeoJSON into :class:`ugv_stack.messages.Goal`, ``signing`` signs and
verifies envelopes (HMAC-SHA256), ``queue`` stores goals and their status changes in SQLite, and
``intake`` ties them into the submit/cancel decision core that the zenoh link calls.
"""
