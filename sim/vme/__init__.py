"""The emulated VME hardware: the firmware of both boards and the serial line between board and host.

- :mod:`sim.vme.firmware`: the frame-grabber and manipulator boards, frame in, frames out;
- :mod:`sim.vme.link`: the line model (bit time at the baud, latency, faults) in virtual time, in
  process, and :mod:`sim.vme.protocol_vlink`, the pyserial port (``vlink://NAME``) onto it;
- :mod:`sim.vme.rig`: both boards on virtual lines around a :class:`~sim.backend.SimRig`, with the
  ``vme`` drivers on them (what the scenarios use);
- :mod:`sim.vme.pty`: the same boards behind pty pairs in real time, for a host in another process.
"""
