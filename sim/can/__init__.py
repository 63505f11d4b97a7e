"""Emulated CiA 402 joint drives on a CAN bus, bridged to the PyBullet arm, with bus fault injection
and a socketcand gateway that lets another process reach them (see :mod:`sim.can.rig`)."""
