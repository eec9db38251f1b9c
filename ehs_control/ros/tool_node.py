"""Options of the short-lived tool nodes (operator calls, replay, the view, fault probes)."""

from __future__ import annotations

__all__ = ["LEAN_NODE"]

#: Options of the short-lived tool nodes: no parameter services, no /rosout. Each endpoint of a
#: new participant has to be matched by every running node; measured here, a full rclpy node
#: joining stalled both 10 kHz Python loops by up to 250 ms.
LEAN_NODE = {"start_parameter_services": False, "enable_rosout": False}
