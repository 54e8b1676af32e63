//! The ROS 2 standard message definitions FALCON's messages use, as `ros2msg` text (comments left out). They
//! go into each recording's schemas, so a reader needs nothing installed to decode a channel.

pub const BUILTIN_TIME: &str = "int32 sec\nuint32 nanosec\n";
pub const STD_HEADER: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
pub const GEOMETRY_POINT: &str = "float64 x\nfloat64 y\nfloat64 z\n";
pub const GEOMETRY_QUATERNION: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
pub const GEOMETRY_POSE: &str = "Point position\nQuaternion orientation\n";
pub const SENSOR_IMAGE: &str = "std_msgs/Header header\n\
uint32 height\n\
uint32 width\n\
string encoding\n\
uint8 is_bigendian\n\
uint32 step\n\
uint8[] data\n";
