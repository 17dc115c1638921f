"""The Redis stores' Lua scripts. Each runs atomically on the Redis (or cluster shard) that holds
the robot. Every script names a robot's keys in one order (``RedisKeys.robot``):

    KEYS[1] lock   KEYS[2] state   KEYS[3] seen (tombstone)   KEYS[4] map   KEYS[5] ids
    KEYS[6] legacy (the older layout's state)   KEYS[7] epoch
    KEYS[8] live   KEYS[9] own (single Redis only: the global session index and the key's one)

On a cluster a robot's keys share one hash tag (``{robot}``) and the epoch key is the one of the
robot's slot, so each script touches one slot; the live index is kept outside the scripts there
(``cluster_store``). Time comes from the caller (``now`` in ms), not from ``TIME``: the index's
expiries only need clocks that agree within seconds, against a TTL of an hour.
"""

# Takes the robot's lock (``token`` given) and reads its session in one step: the state hash, the
# epoch, and the map's and id index's lengths, which must equal the state's ``len``; where no state
# exists, the tombstone and the older layout's state. Read-only apart from the lock (a lock is a
# small write that Redis at maxmemory still refuses, as it should).
READ = """
-- ARGV: token ('' reads without the lock), lease ms, with records ('1'), with the older layout ('1')
if ARGV[1] ~= '' and not redis.call('SET', KEYS[1], ARGV[1], 'NX', 'PX', ARGV[2]) then
  -- held by the caller already: the client library re-sent this script after a lost reply
  if redis.call('GET', KEYS[1]) ~= ARGV[1] then return {0} end
end
local h = redis.call('HGETALL', KEYS[2])
local seen, legacy, records = '', {}, {}
if #h == 0 then
  seen = redis.call('GET', KEYS[3]) or ''
  if ARGV[4] == '1' then
    local old = redis.call('GET', KEYS[6])
    if old then legacy = {old} end
  end
end
if ARGV[3] == '1' then records = redis.call('LRANGE', KEYS[4], 0, -1) end
local epoch = redis.call('GET', KEYS[7])
return {1, h, seen, records, legacy, epoch and {epoch} or {}, redis.call('LLEN', KEYS[4]), redis.call('ZCARD', KEYS[5])}
"""

# A save, which also ends the transaction (it releases the lock): checks the caller holds the lock,
# for a new session on a single Redis drops expired members of the live index and enforces both
# caps, appends the node records not in the map yet (the client library re-sends a script whose
# reply was lost, and its first run may have completed: then the lock is free and the state carries
# the caller's token, which lets the run go on, and it adds nothing twice), trims the map to ``keep``, writes the
# state, TTLs, tombstone and (single Redis) the live index. Its size does not grow with the map.
SAVE = """
-- ARGV: token, blob, ttl ms, tombstone ms, now ms, max sessions, robot, session id, owner, max per owner,
--       keep, new session ('1'), drop the older layout ('1'), listed until (ms, '' to keep), n, records..., ids...
local holder = redis.call('GET', KEYS[1])
if holder ~= ARGV[1] and (holder or redis.call('HGET', KEYS[2], 'tok') ~= ARGV[1]) then return {-1} end
local now, ttl = tonumber(ARGV[5]), tonumber(ARGV[3])
local indexed = #KEYS >= 9
local evicted = {}
local seq, len = 0, 0
if ARGV[12] == '1' and redis.call('EXISTS', KEYS[2]) == 0 then
  if indexed then
    evicted = redis.call('ZRANGEBYSCORE', KEYS[8], '-inf', now)
    if #evicted > 0 then redis.call('ZREMRANGEBYSCORE', KEYS[8], '-inf', now) end
    redis.call('ZREMRANGEBYSCORE', KEYS[9], '-inf', now)
    if redis.call('ZSCORE', KEYS[8], ARGV[7]) == false then
      local full = 0
      if redis.call('ZCARD', KEYS[8]) >= tonumber(ARGV[6]) then full = -2
      elseif redis.call('ZCARD', KEYS[9]) >= tonumber(ARGV[10]) then full = -3 end
      if full ~= 0 then
        table.insert(evicted, 1, full)
        return evicted
      end
    end
  end
  redis.call('DEL', KEYS[4], KEYS[5])
else
  local st = redis.call('HMGET', KEYS[2], 'seq', 'len')
  seq, len = tonumber(st[1] or '0'), tonumber(st[2] or '0')
end
local n = tonumber(ARGV[15])
local pushed = {}
for i = 1, n do
  if redis.call('ZADD', KEYS[5], 'NX', seq + 1, ARGV[15 + n + i]) == 1 then
    seq = seq + 1
    pushed[#pushed + 1] = ARGV[15 + i]
  end
end
if #pushed > 0 then len = redis.call('RPUSH', KEYS[4], unpack(pushed)) end
local keep = tonumber(ARGV[11])
if len > keep then
  redis.call('LTRIM', KEYS[4], len - keep, -1)
  redis.call('ZREMRANGEBYRANK', KEYS[5], 0, len - keep - 1)
  len = keep
end
if ARGV[14] ~= '' then
  redis.call('HSET', KEYS[2], 'state', ARGV[2], 'sid', ARGV[8], 'owner', ARGV[9], 'len', len, 'seq', seq,
             'tok', ARGV[1], 'listed', ARGV[14])
else
  redis.call('HSET', KEYS[2], 'state', ARGV[2], 'sid', ARGV[8], 'owner', ARGV[9], 'len', len, 'seq', seq, 'tok', ARGV[1])
end
redis.call('PEXPIRE', KEYS[2], ttl)
if len > 0 then
  redis.call('PEXPIRE', KEYS[4], ttl)
  redis.call('PEXPIRE', KEYS[5], ttl)
end
if ARGV[13] == '1' then redis.call('DEL', KEYS[6]) end
redis.call('SET', KEYS[3], '1', 'PX', ARGV[4])
if indexed then
  redis.call('ZADD', KEYS[8], now + ttl, ARGV[7])
  redis.call('ZADD', KEYS[9], now + ttl, ARGV[7])
end
redis.call('DEL', KEYS[1])
table.insert(evicted, 1, 1)
return evicted
"""

# The live index and one key's index, pruned: {count, robot is live, owner count, evicted...}.
PRUNE = """
-- KEYS: live, own; ARGV: robot (or ''), now ms
local now = tonumber(ARGV[2])
local evicted = redis.call('ZRANGEBYSCORE', KEYS[1], '-inf', now)
if #evicted > 0 then redis.call('ZREMRANGEBYSCORE', KEYS[1], '-inf', now) end
redis.call('ZREMRANGEBYSCORE', KEYS[2], '-inf', now)
local live = 0
if ARGV[1] ~= '' and redis.call('ZSCORE', KEYS[1], ARGV[1]) ~= false then live = 1 end
table.insert(evicted, 1, redis.call('ZCARD', KEYS[2]))
table.insert(evicted, 1, live)
table.insert(evicted, 1, redis.call('ZCARD', KEYS[1]))
return evicted
"""

UNLOCK = "if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('DEL', KEYS[1]) end return 0"
RENEW = "if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('PEXPIRE', KEYS[1], ARGV[2]) end return 0"

DELETE = """
-- ARGV: token, robot, ended session id (or ''), its tombstone ms
if redis.call('GET', KEYS[1]) ~= ARGV[1] then return -1 end
redis.call('DEL', KEYS[3], KEYS[4], KEYS[5])
if ARGV[3] ~= '' then redis.call('SET', KEYS[3], 'ended:' .. ARGV[3], 'PX', ARGV[4]) end
if #KEYS >= 9 then
  redis.call('ZREM', KEYS[8], ARGV[2])
  redis.call('ZREM', KEYS[9], ARGV[2])
end
return redis.call('DEL', KEYS[2], KEYS[6])
"""

# After a save whose reply was lost (a timeout, a dropped connection): whether it ran. The state
# carries the token of the save that wrote it; when it does not carry the caller's, the caller's
# lock is deleted here, so a save still on its way (sent before the connection was lost) finds the
# lock gone and writes nothing: the answer "not saved" stays true.
SAVED = """
-- KEYS: lock, state; ARGV: token
if redis.call('HGET', KEYS[2], 'tok') == ARGV[1] then return 1 end
if redis.call('GET', KEYS[1]) == ARGV[1] then redis.call('DEL', KEYS[1]) end
return 0
"""
