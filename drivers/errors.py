"""The errors of the hardware-abstraction layer: one hierarchy under :class:`DriverError`.

Each class mixes in the stdlib exception a caller would already catch (``except TimeoutError`` still
works), and foreign exceptions raised inside a backend are re-raised as one of these with ``from err``.

Rule of thumb for callers: a *refused request* (:class:`DriverStateError`, :class:`DriverLimitError`,
:class:`DriverConfigError` raised before anything was sent, :class:`DriverCapabilityError`) leaves the
driver in the state it was in; a *failure of the device or its link* (:class:`DriverTimeoutError`,
:class:`DriverConnectionError`, any other :class:`DriverError` raised by a backend) puts the driver in
``ERROR``, from which ``configure()`` recovers.
"""

from __future__ import annotations


class DriverError(Exception):
    """Base class of every error raised by a driver or the registry.

    Raised as such when a backend fails in a way no subclass describes, for example:

    - the device answered with a malformed or inconsistent reply (wrong image size, NaN joint angles);
    - a frame's timestamp did not increase;
    - an unexpected exception escaped a backend hook (chained as ``__cause__``).
    """


class DriverStateError(DriverError):
    """A request that the driver's lifecycle state does not allow.

    For example:

    - ``command_velocities()`` on an arm that is ``CONFIGURED`` but not ``ACTIVE``;
    - ``read_frame()`` before ``configure()`` or after ``close()``;
    - ``activate()`` on a driver in ``ERROR`` (it must be reconfigured first).
    """


class DriverTimeoutError(DriverError, TimeoutError):
    """A call did not complete within the driver's timeout.

    For example:

    - the frame-grabber board does not reply to a request on its serial line;
    - a CAN drive stops sending its state;
    - a backend hook hangs on a future that is never resolved;
    - on a virtual clock, the reply arrives later (in virtual time) than the timeout allows,
      e.g. a 17 s raw-frame transfer with a 1 s timeout.
    """


class DriverConnectionError(DriverError, ConnectionError):
    """The link to the device could not be opened or was lost.

    For example:

    - the serial port does not exist or is held by another process;
    - the CAN interface is down;
    - the simulated world was disconnected underneath the backend.
    """


class DriverConfigError(DriverError, ValueError):
    """Bad parameters: of a driver's configuration or of a single request.

    For example:

    - a negative timeout or an unknown pixel format in the constructor;
    - a joint-velocity vector with the wrong length or a NaN in it;
    - contour samples whose points and normals differ in shape.
    """


class DriverLimitError(DriverError, ValueError):
    """A command beyond the limits the driver declared in its capabilities; it is refused, not clipped.

    The daemon's safety layer clips commands to the declared limits before they reach a driver, so a
    command that still exceeds them is a bug upstream; the driver sends nothing and keeps running the
    previous command (until the next valid command, or its watchdog). For example:

    - a joint velocity of 4 rad/s on a joint declared at 3.14 rad/s;
    - a velocity of ``inf`` (a ``NaN`` is malformed: :class:`DriverConfigError`).
    """


class DriverCapabilityError(DriverError, NotImplementedError):
    """A request for something the backend declared it cannot do.

    For example:

    - ``read_frame()`` on a grabber whose capabilities say ``full_frames=False`` (edges only).
    """


class BackendNotFoundError(DriverError, LookupError):
    """No backend of that name and role is registered.

    For example:

    - a configuration names ``"pybulet"`` (a typo) as the arm backend;
    - a backend is asked for as a frame grabber but only provides an arm;
    - the third-party distribution that provides a backend is not installed.
    """


class BackendImportError(DriverError, ImportError):
    """A registered backend could not be loaded.

    For example:

    - its module, or a library it needs (a vendor SDK), fails to import;
    - its import string names a class the module does not have;
    - the named object is not a :class:`~drivers.base.FrameGrabber` / :class:`~drivers.base.Arm`.
    """
