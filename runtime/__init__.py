"""The robot side: an asyncio service that takes plans and drives the motors (no numpy, torch or textual)."""
