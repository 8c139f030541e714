"""The virtual TK actuator: CANopen slaves on canopen's LocalNode, with their state on disk."""
