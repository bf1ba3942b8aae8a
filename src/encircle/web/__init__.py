"""The ground station in the browser: a live map, agent table, plots and commands of a running
swarm, and the same page over a recording or a simulation's output folder.

* ``server.WebServer``: asyncio HTTP + WebSocket server (``websockets``) in a background thread, serving
  ``static/`` (hand-written HTML/CSS/JS, nothing from the network) and pushing JSON snapshots with a
  latest-value slot per connection;
* ``live.LiveWeb``: snapshots of a ``GroundStation`` and the page's commands (``encircle ground --web``);
* ``replay.ReplayPlayer``: the same snapshots from a recording / a run folder's ``timeseries`` (``encircle replay X --web``);
* ``snapshot``: the JSON schema both share.
"""
