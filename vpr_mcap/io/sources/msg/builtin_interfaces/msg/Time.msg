# A point in time: whole seconds and the nanoseconds after them
int32 sec
uint32 nanosec
