"""Trace: CAN frames in CANopen and TK terms, live or from a log (DESIGN §13).

``source`` reads frames (a candump parser of its own for the hot path, python-can's
readers for the other formats, the Link's observers live); ``decoder`` turns them into
events (SDO transactions paired, segmented transfers reassembled, EMCY, NMT, heartbeat,
SYNC, PDOs through their mapping); ``stats`` counts frames, bytes and bus load. The job
that drives them is :mod:`tkcli.ops.trace`; nothing here prints.
"""
