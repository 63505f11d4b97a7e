"""The contourservo service: vision, control, and (later) the asyncio loop and its interfaces."""
