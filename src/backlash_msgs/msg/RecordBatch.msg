# /record_batch: messages a node published, handed to the recorder in one message at a low rate
# (node parameter record_batch), so that the recorder needs no reader of its own on the per-sample
# topics (on a small machine a second reliable reader at 4 kHz costs the real-time loop more than it
# can spare). The recorder writes each entry into the bag as the message it is, on its own topic.
#
# Entry i: the serialized message (CDR, with its 4-byte encapsulation header) data[o_i, o_i + size[i])
# with o_i = size[0] + ... + size[i-1], published on topics[topic[i]] at publish_time[i].

# stamp: the wall-clock time the batch was published
std_msgs/Header header

string source              # the publishing node's fully qualified name
uint64 stream              # one stream of entries of the source (its start, wall-clock ns): a node
                           # restarted or configured again starts a new stream at entry 0
uint64 first               # index of entry 0 in the stream: a gap is a lost batch
string[] topics            # resolved names of the topics of the entries
uint8[] topic              # per entry: its index in topics
int64[] publish_time       # per entry: wall-clock time of its publication [ns since the epoch]
uint32[] size              # per entry: length of its serialized message [bytes]
uint8[] data               # the entries' serialized messages, end to end
