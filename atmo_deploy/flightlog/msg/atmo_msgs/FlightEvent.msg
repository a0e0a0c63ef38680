# A discrete event (mode change, failsafe, warning).
uint64 timestamp # [us] Time since system start
string kind # Event category
string detail # Human-readable detail
