# A compressed image: its bytes in the named format (jpeg, png)
std_msgs/Header header
string format
uint8[] data
