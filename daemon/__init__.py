"""The contourservo service: vision, control, the activities of the paper's sequence, the one control
loop that steps them (:mod:`daemon.service`), its zenoh interface, and the ``contourd`` and ``contourctl`` entry points."""
