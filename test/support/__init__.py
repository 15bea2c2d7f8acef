"""Helpers shared by the test files (no test file imports another; pytest collects nothing here).

- ``support.runs``: the bringup as a user runs it (a subprocess), its results, its bag read
  back by an independent decoder;
- ``support.net``: a free loopback port;
- ``support.ros``: an rclpy node of this process spun in a thread (``SpinningNode``) and the
  stranger on the graph built on it (``Intruder``), the line's input topics and names;
- ``support.checks``: assertions on results (ROS-free: unit tests may use them);
- ``support.suite``: the suite's split: a ROS domain per run and per pytest-xdist worker, and
  which tests run on the wall clock (test/conftest.py);
- ``support.modbus``: the shipped register map and mutated copies, the simulator's plant
  numbers, a TCP relay whose link can be cut (the Modbus tests run it in a process).

``checks``, ``net``, ``suite`` and ``modbus`` need no ROS and start no process: unit tests may use them
(test/unit/test_architecture.py checks what each unit test file imports, through these).
"""
