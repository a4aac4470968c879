"""The simulated reader over LLRP (EPCglobal Low Level Reader Protocol 1.0.1 / 1.1).

`testbed reader-server` serves a scenario's robot and reader on TCP (port 5084 by default):
reader software written for a real reader (sllurp, an LTK-based client, ...) connects,
configures and runs ROSpecs, and receives RO_ACCESS_REPORTs with the simulated reader's
reads, Impinj phase/RSSI/Doppler included. Modules, each usable alone:

- `numbers`: the protocol's message and parameter types and status codes;
- `codec`: LLRP binary messages and TLV/TV parameters, bytes in and out;
- `spec`: the parameters the reader takes and gives, as plain data;
- `run`: the scenario's world, route and reader (`ScenarioReader`), one connection's run of
  it (`RouteRun`) with its pose and read files;
- `session`: one connection's LLRP state machine (`Session`), no sockets;
- `server`: the TCP server (`ReaderServer`); `cli`: the command; `client`: a minimal LLRP
  client (tests, benchmarks, scripts).

Protocol notes, the subset implemented and what is left out: `docs/llrp.md`.
"""
