"""The fault-injection suite: cases as a data table, their actions and verdicts, the runner, and
the in-process cases."""
