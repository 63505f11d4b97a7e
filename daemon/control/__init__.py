"""Control: fixation geometry, planning, servoing, estimation of the plane, resolved-rate arm control."""
