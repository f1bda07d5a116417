-- wrk script for the upload benchmarks (scripts/bench-{upload,server,replicas}.sh): POSTs one
-- session file to a new device for every request, since the same bytes for another device are
-- a real upload + fit, where the same device would answer 200 for a repeat.
-- Arguments after `--`: the session file, a station token, a serial prefix (default UP), and
-- the file's content coding if it is pre-encoded (`gzip` or `zstd`; default none: a plain body).
-- Prints one line: requests per second, non-2xx answers, requests.
local counter = 0
local threads = {}
function setup(thread)
    thread:set("tid", #threads)
    table.insert(threads, thread)
end
function init(args)
    local f = assert(io.open(args[1], "rb"))
    wrk.method = "POST"
    wrk.body = f:read("*a")
    f:close()
    wrk.headers["Content-Type"] = "text/csv"
    wrk.headers["Authorization"] = "Bearer " .. args[2]
    prefix = args[3] or "UP"
    if args[4] and args[4] ~= "" then
        wrk.headers["Content-Encoding"] = args[4]
    end
end
function request()
    counter = counter + 1
    return wrk.format(nil, "/api/v1/devices/" .. prefix .. "-" .. tid .. "-" .. counter .. "/sessions")
end
function done(summary, latency, requests)
    io.write(string.format("%.1f %d %d\n", summary.requests / (summary.duration / 1e6),
        summary.errors.status, summary.requests))
end
