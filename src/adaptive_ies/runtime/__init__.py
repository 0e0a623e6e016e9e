"""The plant runtime: the online controller against a live plant over an I/O adapter (OPC UA).

* :mod:`.config` reads the plant file (``adaptive-ies plant serve PLANT.toml``) and the run file
  (``adaptive-ies run RUN.toml``);
* :mod:`.plant` is the plant simulator behind a real OPC UA server;
* :mod:`.adapter` is the I/O interface the runtime talks to (:class:`~.adapter.PlantIO`) and its
  OPC UA implementation; :mod:`.iohost` runs it in a child process that ``adaptive-ies run`` starts
  first, and :mod:`.link` reads the run file's endpoint, security and nodes without the scenario;
* :mod:`.loop` is the tick loop (read, refuse, step, log, checkpoint, write), its modes and its
  watchdog; :mod:`.journal` the JSON-lines log and the atomic checkpoint;
* :mod:`.security` makes certificates and reads passwords; :mod:`.dashboard` serves the live page;
  :mod:`.control` serves the operator's ``SetMode`` method over OPC UA.

This layer sits above the studies and needs the ``[plant]`` extra (asyncua, aiohttp).
"""
