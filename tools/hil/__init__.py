"""Hardware-in-the-loop rehearsal: the mission as separate programs on a shared bus.

``mission``: the file every program reads. ``programs``: the node, plant and UGV
programs. ``launcher``: ``wsan hil``, which runs them all and collects the result.
"""
