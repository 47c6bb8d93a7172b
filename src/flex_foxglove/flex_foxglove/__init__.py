"""Watching the stack in Foxglove: the bridge node, its options, the layout and its preview.

:mod:`.bridge` (the WebSocket bridge node, on the Foxglove SDK), :mod:`.options` (port and
host, the bind check), :mod:`.client` (a standard-library client, for tests and the bench),
:mod:`.preview` (the shipped ``config/foxglove_layout.json`` drawn from a bag).
"""
