# When the data was taken and the frame it is in
builtin_interfaces/Time stamp
string frame_id
