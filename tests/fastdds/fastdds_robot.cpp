// A stand-in ROS 2 robot on eProsima Fast DDS (the default RMW of Humble and Jazzy), for tests:
// code we did not write on the robot's side of `distrecon bridge ros2 --style dds`.
//
// It is what rmw_fastrtps puts on the wire for a diff-drive robot in namespace NS of a domain:
// a subscription to rt/NS/cmd_vel of geometry_msgs::msg::dds_::TwistStamped_ (or Twist_ with
// --twist), reliable, volatile, keep last 10 (ROS 2's default profile), and a publisher of
// rt/NS/odom, nav_msgs::msg::dds_::Odometry_ (reliable, or best effort with --best-effort), at
// 50 Hz, of a unicycle integrating the last command, its odometry frame starting at zero where
// it stands (header.frame_id odom, child_frame_id base_link). The CDR (plain CDR, little endian,
// XCDR1) is written and read by Fast CDR; the types are written out by hand from the ROS 2
// message definitions (rosidl's field order), as rosidl_typesupport_fastrtps does.
//
// Loopback only: the built-in transports are replaced by one UDPv4 transport whitelisted to
// 127.0.0.1, no multicast locators, discovery by unicast to the initial peer 127.0.0.1.
// It prints "ready" once its endpoints exist, one line per command taken ("cmd v w"), and runs
// until SIGTERM/SIGINT.
//
// usage: fastdds_robot DOMAIN NAMESPACE [--twist] [--best-effort]

#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <mutex>
#include <string>
#include <thread>

#include <fastcdr/Cdr.h>
#include <fastcdr/FastBuffer.h>
#include <fastdds/dds/domain/DomainParticipant.hpp>
#include <fastdds/dds/domain/DomainParticipantFactory.hpp>
#include <fastdds/dds/publisher/DataWriter.hpp>
#include <fastdds/dds/publisher/Publisher.hpp>
#include <fastdds/dds/subscriber/DataReader.hpp>
#include <fastdds/dds/subscriber/DataReaderListener.hpp>
#include <fastdds/dds/subscriber/SampleInfo.hpp>
#include <fastdds/dds/subscriber/Subscriber.hpp>
#include <fastdds/dds/topic/TopicDataType.hpp>
#include <fastdds/dds/topic/TypeSupport.hpp>
#include <fastdds/rtps/transport/UDPv4TransportDescriptor.h>

using namespace eprosima::fastdds::dds;
using eprosima::fastcdr::Cdr;
using eprosima::fastcdr::FastBuffer;
using eprosima::fastrtps::rtps::SerializedPayload_t;
using eprosima::fastrtps::rtps::InstanceHandle_t;

static std::atomic<bool> running{true};

struct Header { int32_t sec = 0; uint32_t nanosec = 0; std::string frame_id; };
struct Cmd { bool stamped = true; Header header; double linear[3] = {0, 0, 0}; double angular[3] = {0, 0, 0}; };
struct Odom {
  Header header; std::string child_frame_id;
  double position[3] = {0, 0, 0}; double orientation[4] = {0, 0, 0, 1}; double pose_cov[36] = {};
  double linear[3] = {0, 0, 0}; double angular[3] = {0, 0, 0}; double twist_cov[36] = {};
};

static void put_header(Cdr& c, const Header& h) { c << h.sec << h.nanosec << h.frame_id; }
static void get_header(Cdr& c, Header& h) { c >> h.sec >> h.nanosec >> h.frame_id; }

// a type written by hand in rosidl's field order; plain CDR (DDS_CDR encapsulation, little endian)
template <class T>
class HandType : public TopicDataType {
 public:
  HandType(const char* name, uint32_t max_size, bool stamped = true) : stamped_(stamped) {
    setName(name);
    m_typeSize = max_size;
    m_isGetKeyDefined = false;
    auto_fill_type_object(false);  // as rmw_fastrtps: matched by type name
    auto_fill_type_information(false);
  }
  bool serialize(void* data, SerializedPayload_t* payload) override {
    FastBuffer fb(reinterpret_cast<char*>(payload->data), payload->max_size);
    Cdr c(fb, Cdr::LITTLE_ENDIANNESS, Cdr::DDS_CDR);
    payload->encapsulation = CDR_LE;
    try {
      c.serialize_encapsulation();
      write(c, *static_cast<T*>(data));
    } catch (...) { return false; }
    payload->length = static_cast<uint32_t>(c.getSerializedDataLength());
    return true;
  }
  bool deserialize(SerializedPayload_t* payload, void* data) override {
    FastBuffer fb(reinterpret_cast<char*>(payload->data), payload->length);
    Cdr c(fb, Cdr::DEFAULT_ENDIAN, Cdr::DDS_CDR);
    try {
      c.read_encapsulation();
      read(c, *static_cast<T*>(data));
    } catch (...) { return false; }
    return true;
  }
  std::function<uint32_t()> getSerializedSizeProvider(void*) override {
    uint32_t size = m_typeSize;
    return [size]() { return size; };
  }
  void* createData() override { auto* t = new T(); set_kind(*t); return t; }
  void deleteData(void* data) override { delete static_cast<T*>(data); }
  bool getKey(void*, InstanceHandle_t*, bool) override { return false; }

 private:
  bool stamped_;
  void set_kind(Cmd& c) { c.stamped = stamped_; }
  void set_kind(Odom&) {}
  static void write(Cdr& c, const Odom& o) {
    put_header(c, o.header);
    c << o.child_frame_id;
    for (double v : o.position) c << v;
    for (double v : o.orientation) c << v;
    for (double v : o.pose_cov) c << v;
    for (double v : o.linear) c << v;
    for (double v : o.angular) c << v;
    for (double v : o.twist_cov) c << v;
  }
  static void read(Cdr& c, Cmd& m) {
    if (m.stamped) get_header(c, m.header);
    for (double& v : m.linear) c >> v;
    for (double& v : m.angular) c >> v;
  }
  static void read(Cdr&, Odom&) {}
  static void write(Cdr&, const Cmd&) {}
};

struct CmdListener : public DataReaderListener {
  std::mutex lock;
  double v = 0.0, w = 0.0;
  bool stamped = true;
  void on_data_available(DataReader* reader) override {
    Cmd cmd;
    cmd.stamped = stamped;
    SampleInfo info;
    while (reader->take_next_sample(&cmd, &info) == ReturnCode_t::RETCODE_OK) {
      if (!info.valid_data) continue;
      {
        std::lock_guard<std::mutex> g(lock);
        v = cmd.linear[0];
        w = cmd.angular[2];
      }
      std::printf("cmd %.6f %.6f\n", cmd.linear[0], cmd.angular[2]);
      std::fflush(stdout);
    }
  }
};

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s DOMAIN NAMESPACE [--twist] [--best-effort]\n", argv[0]);
    return 2;
  }
  int domain = std::atoi(argv[1]);
  std::string ns = argv[2];
  bool twist = false, best_effort = false;
  for (int i = 3; i < argc; ++i) {
    twist |= std::strcmp(argv[i], "--twist") == 0;
    best_effort |= std::strcmp(argv[i], "--best-effort") == 0;
  }
  std::signal(SIGTERM, [](int) { running = false; });
  std::signal(SIGINT, [](int) { running = false; });

  DomainParticipantQos pqos;
  pqos.name("fastdds_robot");
  pqos.transport().use_builtin_transports = false;
  auto udp = std::make_shared<eprosima::fastdds::rtps::UDPv4TransportDescriptor>();
  udp->interfaceWhiteList.push_back("127.0.0.1");
  pqos.transport().user_transports.push_back(udp);
  auto& builtin = pqos.wire_protocol().builtin;
  eprosima::fastrtps::rtps::Locator_t peer;
  eprosima::fastrtps::rtps::IPLocator::setIPv4(peer, "127.0.0.1");
  peer.port = 0;  // every participant index's discovery port (Fast DDS fills them in)
  builtin.initialPeersList.push_back(peer);
  eprosima::fastrtps::rtps::Locator_t meta;  // unicast metatraffic on loopback, no multicast
  eprosima::fastrtps::rtps::IPLocator::setIPv4(meta, "127.0.0.1");
  builtin.metatrafficUnicastLocatorList.push_back(meta);
  eprosima::fastrtps::rtps::Locator_t user;
  eprosima::fastrtps::rtps::IPLocator::setIPv4(user, "127.0.0.1");
  pqos.wire_protocol().default_unicast_locator_list.push_back(user);
  builtin.avoid_builtin_multicast = true;

  DomainParticipant* participant = DomainParticipantFactory::get_instance()->create_participant(domain, pqos);
  if (!participant) { std::fprintf(stderr, "no participant\n"); return 1; }
  TypeSupport cmd_type(new HandType<Cmd>(twist ? "geometry_msgs::msg::dds_::Twist_"
                                               : "geometry_msgs::msg::dds_::TwistStamped_", 4 + 8 + 4 + 256 + 48 + 8,
                                         !twist));
  TypeSupport odom_type(new HandType<Odom>("nav_msgs::msg::dds_::Odometry_", 4 + 2 * (8 + 260) + 8 * (7 + 36 + 6 + 36) + 16));
  cmd_type.register_type(participant);
  odom_type.register_type(participant);
  Topic* cmd_topic = participant->create_topic("rt/" + ns + "/cmd_vel", cmd_type.get_type_name(), TOPIC_QOS_DEFAULT);
  Topic* odom_topic = participant->create_topic("rt/" + ns + "/odom", odom_type.get_type_name(), TOPIC_QOS_DEFAULT);

  DataReaderQos rqos = DATAREADER_QOS_DEFAULT;  // ROS 2's default profile
  rqos.reliability().kind = RELIABLE_RELIABILITY_QOS;
  rqos.durability().kind = VOLATILE_DURABILITY_QOS;
  rqos.history().kind = KEEP_LAST_HISTORY_QOS;
  rqos.history().depth = 10;
  CmdListener listener;
  listener.stamped = !twist;
  Subscriber* sub = participant->create_subscriber(SUBSCRIBER_QOS_DEFAULT);
  DataReader* reader = sub->create_datareader(cmd_topic, rqos, &listener);

  DataWriterQos wqos = DATAWRITER_QOS_DEFAULT;
  wqos.reliability().kind = best_effort ? BEST_EFFORT_RELIABILITY_QOS : RELIABLE_RELIABILITY_QOS;
  wqos.durability().kind = VOLATILE_DURABILITY_QOS;
  wqos.history().kind = KEEP_LAST_HISTORY_QOS;
  wqos.history().depth = 10;
  Publisher* pub = participant->create_publisher(PUBLISHER_QOS_DEFAULT);
  DataWriter* writer = pub->create_datawriter(odom_topic, wqos);
  if (!reader || !writer) { std::fprintf(stderr, "no endpoints\n"); return 1; }
  std::printf("ready\n");
  std::fflush(stdout);

  const double dt = 0.02;  // s: 50 Hz, as the fake robot of distrecon
  double x = 0.0, y = 0.0, th = 0.0;
  auto next = std::chrono::steady_clock::now();
  while (running) {
    double v, w;
    {
      std::lock_guard<std::mutex> g(listener.lock);
      v = listener.v;
      w = listener.w;
    }
    x += v * std::cos(th) * dt;  // the unicycle, Euler steps
    y += v * std::sin(th) * dt;
    th = std::atan2(std::sin(th + w * dt), std::cos(th + w * dt));
    Odom o;
    auto now = std::chrono::system_clock::now().time_since_epoch();
    auto ns_now = std::chrono::duration_cast<std::chrono::nanoseconds>(now).count();
    o.header.sec = static_cast<int32_t>(ns_now / 1000000000LL);
    o.header.nanosec = static_cast<uint32_t>(ns_now % 1000000000LL);
    o.header.frame_id = "odom";
    o.child_frame_id = "base_link";
    o.position[0] = x;
    o.position[1] = y;
    o.orientation[2] = std::sin(th / 2);
    o.orientation[3] = std::cos(th / 2);
    o.linear[0] = v;
    o.angular[2] = w;
    writer->write(&o);
    next += std::chrono::microseconds(20000);
    std::this_thread::sleep_until(next);
  }
  participant->delete_contained_entities();
  DomainParticipantFactory::get_instance()->delete_participant(participant);
  return 0;
}
